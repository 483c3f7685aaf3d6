"""This package's master for an exported system (.ssp): fixed step, every FMU through
fmpy, in one of two orders.

- "gauss-seidel" (default): components step in the order of the SSD; each sets its
  inputs from the outputs as they are when its turn comes. The export lists the ECUs,
  then the plants, then the bus, which is exactly the step of the in-process master:
  ECUs sample the plants at t and the frames delivered by t, plants step with the
  commands delivered by t, the bus carries the frames sent at t to t + h.
- "jacobi": every component takes its inputs from the outputs at the start of the step,
  as fmpy's simulate_ssp and libcosim's fixed-step algorithm do: each hop through a
  connection costs one step.

Outputs read after initialisation are the first values passed on (libcosim does the
same; fmpy's simulate_ssp passes 0.0 instead).
"""

from __future__ import annotations

import tempfile
import zipfile
from contextlib import ExitStack
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from ...errors import InputError
from ...results.record import SignalRecord
from ..host import ExtractedFmu, FmuInstance, keep_private_modes
from ..host import logging_callbacks  # noqa: F401  (API)
from ..ssp import SystemStructure, read_ssp

# a bound on a master's loop, so a typo (--stop-time 1e300) does not run for ever
MAX_STEPS = 10_000_000

ORDERS = ("gauss-seidel", "jacobi")
_KINDS = ("Real", "Integer", "Boolean")


@dataclass
class SystemResult(SignalRecord):
    """What simulate_system recorded: result["AV1.x_m"] is an (n+1,) array at t_s,
    result.signal("x_m") the (n+1, N) array of every component with an output x_m (in
    the SSD's component order)."""

    t_s: np.ndarray                     # (n+1,) communication points
    outputs: dict[str, np.ndarray]      # "Component.variable" -> (n+1,) values at t_s
    system: SystemStructure

    def __getitem__(self, key: str) -> np.ndarray:
        try:
            return self.outputs[key]
        except (KeyError, TypeError):
            return super().__getitem__(key)   # raises a KeyError naming the key

    def __iter__(self):
        return iter(self.outputs)

    def __len__(self) -> int:
        return len(self.outputs)

    def components(self) -> tuple[str, ...]:
        return tuple(self._by_component)

    def variables(self, component: str) -> tuple[str, ...]:
        return self._by_component.get(component, ())

    def _column(self, component: str, variable: str) -> np.ndarray:
        return self.outputs[f"{component}.{variable}"]

    @cached_property
    def _by_component(self) -> dict[str, tuple[str, ...]]:
        found: dict[str, list[str]] = {}
        for key in self.outputs:
            comp, _, var = key.rpartition(".")
            found.setdefault(comp, []).append(var)
        order = [c.name for c in self.system.components if c.name in found]
        order += [c for c in found if c not in order]
        return {c: tuple(found[c]) for c in order}


class _Component:
    """A component of the system: its FMU instance, its parameters, and the readers and
    writers of its connections."""

    def __init__(self, name: str, fmu: ExtractedFmu, parameters: dict):
        self.name = name
        self.fmu = fmu
        self.parameters = parameters
        self.inputs: dict[str, list] = {}   # kind -> [(variable, source key)]
        self.instance: FmuInstance | None = None

    def start(self, start_s: float, stop_s: float) -> None:
        self.instance = inst = self.fmu.instance(self.name)
        inst.start(self.parameters, start_s, stop_s)
        by_kind: dict[str, list] = {}
        for v in self.fmu.md.modelVariables:
            if v.causality == "output" and v.type in _KINDS:
                by_kind.setdefault(v.type, []).append(v.name)
        self._out = [(inst.reader(names, kind), [f"{self.name}.{n}" for n in names])
                     for kind, names in by_kind.items()]
        self._in = [(inst.writer([name for name, _ in pairs], kind), [src for _, src in pairs])
                    for kind, pairs in self.inputs.items()]

    def read(self, values: dict) -> None:
        for read, keys in self._out:
            values.update(zip(keys, read()))

    def write(self, values: dict) -> None:
        for write, sources in self._in:
            write([values[src] for src in sources])


def simulate_system(ssp_path, *, stop_time_s: float | None = None, step_s: float | None = None,
                    order: str = "gauss-seidel", parameters: dict | None = None,
                    record: list[str] | None = None, progress=None) -> SystemResult:
    """Run the system of an .ssp from its start time to stop_time_s (default: its
    default experiment) at step_s (default: its base step); return every output of
    every component at every communication point. parameters: {"Component.name": value}
    set on top of the SSD's parameter values. record: the "Component.variable" outputs
    to keep (default: all)."""
    if order not in ORDERS:
        raise InputError("order", f"unknown order {order!r}; use one of {', '.join(ORDERS)}")
    system = read_ssp(ssp_path)
    stop = system.stop_s if stop_time_s is None else float(stop_time_s)
    h = system.step_s if step_s is None else float(step_s)
    if not h > 0 or not stop > system.start_s:
        raise InputError("stop time / step", f"need step > 0 and stop > start (got step {h}, stop {stop})")
    n = int(round((stop - system.start_s) / h))
    with ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fmu_setm_cosim_")))
        with zipfile.ZipFile(ssp_path) as z:
            z.extractall(tmp)
        keep_private_modes(ssp_path, tmp)   # FMUs that carry keys stay 0600
        fmus: dict[str, ExtractedFmu] = {}
        components: list[_Component] = []
        for c in system.components:
            if c.fmu not in fmus:
                fmus[c.fmu] = ExtractedFmu.opened(stack, tmp / "resources" / c.fmu, str(tmp / c.fmu[:-4]),
                                                  name=f"{ssp_path}: resources/{c.fmu}")
            fmu = fmus[c.fmu]
            params = {name: value for name, _, value in c.parameters}
            for key, value in (parameters or {}).items():
                comp, _, name = key.partition(".")
                if comp == c.name:
                    if name not in fmu.variables:
                        raise InputError(key, "no such variable in that component; check the name")
                    params[name] = value
            for name in params:
                if name not in fmu.variables:
                    raise InputError(f"{c.name}.{name}", "the SSD sets a parameter the FMU does not have")
            components.append(_Component(c.name, fmu, params))
        by_name = {comp.name: comp for comp in components}
        for k in system.connections:
            dst = by_name[k.end_element]
            v = dst.fmu.variables.get(k.end_connector)
            if v is None or k.start_element not in by_name or k.start_connector not in by_name[k.start_element].fmu.variables:
                raise InputError(f"{k.start_element}.{k.start_connector} -> {k.end_element}.{k.end_connector}",
                                 "the SSD connects a variable an FMU does not have")
            dst.inputs.setdefault(v.type, []).append((v.name, f"{k.start_element}.{k.start_connector}"))
        for comp in components:
            comp.start(system.start_s, stop)
            stack.callback(comp.instance.close)
        values: dict = {}
        for comp in components:
            comp.read(values)
        keys = list(values) if record is None else list(record)
        unknown = [key for key in keys if key not in values]
        if unknown:
            raise InputError(", ".join(unknown), "not an output of the system; record outputs as Component.variable")
        rows = [[values[key] for key in keys]]
        jacobi = order == "jacobi"
        steppers = [(comp, comp.instance.stepper()) for comp in components]
        for step in range(n):
            t = system.start_s + step * h
            snapshot = dict(values) if jacobi else values
            for comp, do_step in steppers:
                comp.write(snapshot)
                do_step(t, h)
                comp.read(values)
            if keys:
                rows.append([values[key] for key in keys])
            if progress is not None:
                progress(step + 1, n)
        data = np.array(rows, dtype=float).reshape(len(rows), len(keys))
        t_s = system.start_s + np.arange(n + 1) * h if keys else np.array([system.start_s, stop])
        return SystemResult(t_s, {key: data[:, j] for j, key in enumerate(keys)}, system)

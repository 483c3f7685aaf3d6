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

import shutil
import tempfile
import zipfile
from ctypes import byref
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Error)
from fmpy.logging import addLoggerProxy

from .errors import SetmError
from .ssp import SystemStructure, read_ssp

ORDERS = ("gauss-seidel", "jacobi")
_GET = {"Real": "getReal", "Integer": "getInteger", "Boolean": "getBoolean"}
_SET = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean"}


@dataclass
class SystemResult:
    t_s: np.ndarray                     # (n+1,) communication points
    outputs: dict[str, np.ndarray]      # "Component.variable" -> (n+1,) values at t_s
    system: SystemStructure

    def __getitem__(self, key: str) -> np.ndarray:
        return self.outputs[key]


def logging_callbacks(on_message) -> fmi2CallbackFunctions:
    """FMI 2.0 callbacks that hand every message the FMU logs to on_message(status,
    text). Keep the returned object alive as long as the instance."""
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(
        lambda env, instance, status, category, message: on_message(status, message.decode(errors="replace")))
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(callbacks))  # the FMI logger is variadic: fmpy formats in C
    return callbacks


class _Instance:
    def __init__(self, name: str, unzipdir: str, md, parameters):
        self.name = name
        self.vars = {v.name: v for v in md.modelVariables}
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.outputs = [v.name for v in md.modelVariables if v.causality == "output"]
        self.inputs: dict[str, list] = {}   # kind -> [(vr, source key)]
        self.parameters = parameters
        self.errors: list[str] = []

    def _keep_error(self, status: int, message: str) -> None:
        if status >= fmi2Error:
            self.errors.append(message)

    def start(self, start_s: float, stop_s: float) -> None:
        fmu = self.fmu
        # the FMU's error messages are kept, so a refused call can say why; ctypes
        # callbacks must outlive the instance
        self._callbacks = logging_callbacks(self._keep_error)
        fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        fmu.setupExperiment(startTime=start_s, stopTime=stop_s)
        fmu.enterInitializationMode()
        for name, kind, value in self.parameters:
            v = self.vars.get(name)
            if v is None:
                raise SetmError(f"{self.name}.{name}", "the SSD sets a parameter the FMU does not have")
            if kind == "String":
                fmu.setString([v.valueReference], [str(value)])
            else:
                getattr(fmu, _SET[kind])([v.valueReference], [value])
        fmu.exitInitializationMode()
        by_kind: dict[str, list] = {}
        for name in self.outputs:
            v = self.vars[name]
            if v.type in _GET:
                by_kind.setdefault(v.type, []).append((v.valueReference, f"{self.name}.{name}"))
        self._out = {k: ([vr for vr, _ in lst], [key for _, key in lst]) for k, lst in by_kind.items()}

    def read(self, values: dict) -> None:
        for kind, (vrs, keys) in self._out.items():
            values.update(zip(keys, getattr(self.fmu, _GET[kind])(vrs)))

    def write(self, values: dict) -> None:
        for kind, pairs in self.inputs.items():
            getattr(self.fmu, _SET[kind])([vr for vr, _ in pairs], [values[src] for _, src in pairs])


def simulate_system(ssp_path, *, stop_time_s: float | None = None, step_s: float | None = None,
                    order: str = "gauss-seidel", parameters: dict | None = None,
                    record: list[str] | None = None, progress=None) -> SystemResult:
    """Run the system of an .ssp from its start time to stop_time_s (default: its
    default experiment) at step_s (default: its base step); return every output of
    every component at every communication point. parameters: {"Component.name": value}
    set on top of the SSD's parameter values. record: the "Component.variable" outputs
    to keep (default: all)."""
    if order not in ORDERS:
        raise SetmError("order", f"unknown order {order!r}; use one of {', '.join(ORDERS)}")
    system = read_ssp(ssp_path)
    stop = system.stop_s if stop_time_s is None else float(stop_time_s)
    h = system.step_s if step_s is None else float(step_s)
    if not h > 0 or not stop > system.start_s:
        raise SetmError("stop time / step", f"need step > 0 and stop > start (got step {h}, stop {stop})")
    n = int(round((stop - system.start_s) / h))
    tmp = Path(tempfile.mkdtemp(prefix="fmu_setm_cosim_"))
    instances: list[_Instance] = []
    try:
        with zipfile.ZipFile(ssp_path) as z:
            z.extractall(tmp)
        unzipped = {}
        for c in system.components:
            if c.fmu not in unzipped:
                fmu_file = tmp / "resources" / c.fmu
                unzipped[c.fmu] = (extract(str(fmu_file), unzipdir=str(tmp / c.fmu[:-4])),
                                   read_model_description(str(fmu_file)))
            unzipdir, md = unzipped[c.fmu]
            params = {name: (kind, value) for name, kind, value in c.parameters}
            for key, value in (parameters or {}).items():
                comp, _, name = key.partition(".")
                if comp == c.name:
                    v = next((v for v in md.modelVariables if v.name == name), None)
                    if v is None:
                        raise SetmError(key, "no such variable in that component; check the name")
                    params[name] = (v.type, value)
            instances.append(_Instance(c.name, unzipdir, md,
                                       [(name, kind, value) for name, (kind, value) in params.items()]))
        by_name = {inst.name: inst for inst in instances}
        for k in system.connections:
            dst = by_name[k.end_element]
            v = dst.vars.get(k.end_connector)
            if v is None or k.start_element not in by_name or k.start_connector not in by_name[k.start_element].vars:
                raise SetmError(f"{k.start_element}.{k.start_connector} -> {k.end_element}.{k.end_connector}",
                                "the SSD connects a variable an FMU does not have")
            dst.inputs.setdefault(v.type, []).append((v.valueReference, f"{k.start_element}.{k.start_connector}"))
        current = None
        try:
            for current in instances:
                current.start(system.start_s, stop)
        except FMICallException as exc:
            raise SetmError(current.name, f"{exc}: " + ("; ".join(current.errors) or "no message")) from None
        values: dict = {}
        for inst in instances:
            inst.read(values)
        keys = list(values) if record is None else list(record)
        unknown = [key for key in keys if key not in values]
        if unknown:
            raise SetmError(", ".join(unknown), "not an output of the system; record outputs as Component.variable")
        rows = [[values[key] for key in keys]]
        jacobi = order == "jacobi"
        for step in range(n):
            t = system.start_s + step * h
            snapshot = dict(values) if jacobi else values
            for inst in instances:
                inst.write(snapshot)
                try:
                    inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
                except FMICallException as exc:
                    raise SetmError(f"{inst.name} at t = {t:g} s",
                                    f"{exc}: " + ("; ".join(inst.errors) or "no message")) from None
                inst.read(values)
            if keys:
                rows.append([values[key] for key in keys])
            if progress is not None:
                progress(step + 1, n)
        for inst in instances:
            inst.fmu.terminate()
        data = np.array(rows, dtype=float).reshape(len(rows), len(keys))
        t_s = system.start_s + np.arange(n + 1) * h if keys else np.array([system.start_s, stop])
        return SystemResult(t_s, {key: data[:, j] for j, key in enumerate(keys)}, system)
    finally:
        for inst in instances:
            if getattr(inst.fmu, "component", None) is not None:
                inst.fmu.freeInstance()
        shutil.rmtree(tmp, ignore_errors=True)

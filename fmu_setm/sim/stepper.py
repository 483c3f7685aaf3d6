"""The one fixed-step loop every runtime is built on, and the plants it steps.

Order within one step at t_k:
  1. before(k, t): every stage takes what the bus delivered by t_k (the gateway puts
     commands at the plants' inputs, the monitor logs);
  2. the plants' outputs at t_k are sampled (the sensors);
  3. after(k, t, rows): every stage acts on the samples (ECUs evaluate their triggers
     and send, the rig publishes sensor frames);
  4. the run is paced to the wall clock, if asked;
  5. every plant FMU steps from t_k to t_{k+1}.

SIGINT and SIGTERM (fmu_setm.signals) are acted on only here, between two steps, never
inside an FMU call: the loop raises fmu_setm.errors.Interrupted carrying the last step
whose stages all ran, and the caller's ExitStack then closes the log, frees the FMU
instances and removes the temp folders.

The in-process run, the split rig and the bench's floor are this loop with different
stages (sim.run, sim.rig, sim.bench).
"""

from __future__ import annotations

from array import array
from contextlib import ExitStack
from typing import Protocol

import numpy as np

from fmu_setm.models.plant import INPUT_NAMES, OUTPUT_NAMES

from .. import signals
from ..fmi.host import ExtractedFmu
from ..scenario import plant_start_values


class Stage(Protocol):
    def before(self, k: int, t_s: float) -> None: ...

    def after(self, k: int, t_s: float, rows: list[list[float]]) -> None: ...


class Plant:
    """One vehicle's plant FMU instance: outputs in models.plant.OUTPUT_NAMES order, the
    force command in, one step."""

    def __init__(self, fmu: ExtractedFmu, name: str, start_values: dict):
        with signals.deferred():   # instantiate and initialise: FMU calls
            self.instance = inst = fmu.instance(name)
            try:
                inst.start(start_values)
            except BaseException:
                inst.close()
                raise
        self.outputs = inst.reader(OUTPUT_NAMES)
        self._write = inst.writer(INPUT_NAMES)
        self.step = inst.stepper()

    def set_command(self, fx_n: float, fy_n: float) -> None:
        self._write((fx_n, fy_n))

    def close(self) -> None:
        with signals.deferred():   # terminate and free: FMU calls
            self.instance.close()


def open_plants(stack: ExitStack, sc, fmu_path) -> list[Plant]:
    """Every vehicle's plant of the scenario, closed (and the FMU's folder removed) when
    `stack` closes."""
    fmu = ExtractedFmu.opened(stack, fmu_path)
    plants = []
    for i, v in enumerate(sc.vehicles):
        p = Plant(fmu, v.name, plant_start_values(sc, i))
        stack.callback(p.close)
        plants.append(p)
    return plants


def run_steps(plants: list[Plant], n_steps: int, step_s: float, stages=(), *, pace=None,
              progress=None, record: bool = True) -> array | None:
    """Step the plants n_steps times. Returns the plant outputs at every step as one flat
    array of (n + 1) x plants x len(OUTPUT_NAMES) floats (see outputs_array), or None
    when record is False. A signal (fmu_setm.signals) is acted on before a step begins:
    Interrupted(step=k - 1, t_s=(k - 1) * step_s) when steps 0..k - 1 are complete (their
    stages ran, the plants stepped to t_k)."""
    with signals.deferred():
        return _run_steps(plants, n_steps, step_s, stages, pace, progress, record)


def _run_steps(plants, n_steps, step_s, stages, pace, progress, record):
    # flat floats, not a list of lists per step: kept containers would make the
    # garbage collector walk every step recorded so far, again and again
    rows = array("d") if record else None
    keep = rows.extend if record else None
    outputs = [p.outputs for p in plants]
    steps = [p.step for p in plants]
    befores = [s.before for s in stages if getattr(s, "before", None) is not None]
    afters = [s.after for s in stages if getattr(s, "after", None) is not None]
    progress_every = max(n_steps // 200, 1)
    check = signals.check
    pending = signals.pending
    for k in range(n_steps + 1):
        if pending() is not None:
            check(step=k - 1 if k else None, t_s=(k - 1) * step_s if k else None)
        t = k * step_s
        for before in befores:
            before(k, t)
        outs = [read() for read in outputs]
        if keep is not None:
            for o in outs:
                keep(o)
        for after in afters:
            after(k, t, outs)
        if pace is not None:
            pace(t)
        if k < n_steps:
            for step in steps:
                step(t, step_s)
        if progress is not None and k % progress_every == 0:
            progress(k, n_steps)
    return rows


def outputs_array(rows: array, n_plants: int) -> np.ndarray:
    """The (n + 1, plants, len(OUTPUT_NAMES)) array of what run_steps recorded."""
    return np.frombuffer(rows, dtype=np.float64).reshape(-1, n_plants, len(OUTPUT_NAMES)).copy()

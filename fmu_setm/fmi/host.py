"""The one FMU host of the package: an FMI 2.0 co-simulation FMU extracted once, and its
instances stepped through fmpy. The in-process run, the split rig, the bench floor and
the master for exported systems all use these two classes.

An extracted FMU is removed when it is closed (use `with`), on every path: a normal
end, an error, Ctrl-C.
"""

from __future__ import annotations

import itertools
import os
import shutil
import tempfile
import weakref
import zipfile
from ctypes import byref
from pathlib import Path

from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2Boolean, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Error, fmi2Integer, fmi2Real,
                       fmi2True, fmi2ValueReference, fmi2Warning, printLogMessage)
from fmpy.logging import addLoggerProxy

from .. import signals
from ..errors import InputError, SimulationError

_CTYPE = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}


# fmpy formats the variadic FMI logger's message in C (addLoggerProxy) and hands it to ONE
# global Python logger, the one registered last, for every instance in the process: each
# instance's own logger would get every instance's messages, and a freed one would be
# called still (a crash). So one logger, alive as long as the process, is registered,
# and it hands each message to the instance whose componentEnvironment the callbacks
# carry; messages of callbacks that are not this module's (fmpy's default ones) go to
# fmpy's own printer, as they would without this module.
_SINKS: dict = {}
_NEXT_ENVIRONMENT = itertools.count(1)


def _dispatch(env, instance, status, category, message):
    ref = _SINKS.get(env)
    callbacks = ref() if ref is not None else None
    if callbacks is not None:
        callbacks.on_message(status, message.decode(errors="replace"))
    elif env is None:
        printLogMessage(env, instance, status, category, message)


_DISPATCHER = fmi2CallbackLoggerTYPE(_dispatch)


def logging_callbacks(on_message) -> fmi2CallbackFunctions:
    """FMI 2.0 callbacks that hand every message the FMU logs to on_message(status,
    text), and only that FMU's. Keep the returned object alive as long as the instance."""
    callbacks = fmi2CallbackFunctions()
    env = next(_NEXT_ENVIRONMENT)
    # the callbacks keep on_message; the table only points at them, so an instance that
    # holds its callbacks does not live on through it
    callbacks.on_message = on_message
    _SINKS[env] = weakref.ref(callbacks)
    weakref.finalize(callbacks, _SINKS.pop, env, None)
    callbacks.logger = _DISPATCHER
    callbacks.componentEnvironment = env
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(callbacks))
    return callbacks


def keep_private_modes(zip_path, unzipdir) -> None:
    """Unzipping drops the modes a zip (an FMU, an .ssp) records: a file it records as
    readable by its owner only (a key file in an FMU's resources, fmi.build; an FMU
    that holds one) gets that mode back in unzipdir."""
    root = Path(unzipdir).resolve()
    with zipfile.ZipFile(zip_path) as z:
        for info in z.infolist():
            mode = (info.external_attr >> 16) & 0o777
            if mode and not mode & 0o077 and not info.is_dir():
                target = (root / info.filename).resolve()
                # (a name that points outside the folder was not extracted there either)
                if target.is_relative_to(root) and target.is_file():
                    os.chmod(target, mode)


def model_description(path, name: str | None = None):
    """fmpy's model description of the FMU at path; InputError naming the FMU (name, or
    the path) for a missing file or one that is no FMU (no zip, no or a broken
    modelDescription.xml), instead of the zip or XML error from inside fmpy."""
    path = Path(path)
    name = name or str(path)
    if not path.is_file():
        raise InputError(name, "missing; export the system again (fmu-setm export)")
    try:
        return read_model_description(str(path))
    except Exception as exc:   # noqa: BLE001 - zipfile, lxml, KeyError, fmpy's own: all mean "no FMU"
        raise InputError(name, f"not a readable FMU ({type(exc).__name__}: {' '.join(str(exc).split())[:120]}); "
                               "export the system again (fmu-setm export)") from None


class ExtractedFmu:
    """An FMU file unpacked into a folder of its own, with its model description."""

    def __init__(self, path, unzipdir=None, name: str | None = None):
        self.path = Path(path)
        self.md = model_description(self.path, name)
        self._own_dir = unzipdir is None
        self.unzipdir = unzipdir or tempfile.mkdtemp(prefix="fmu_setm_fmu_")
        try:
            extract(str(self.path), unzipdir=self.unzipdir)
            keep_private_modes(self.path, self.unzipdir)
        except BaseException:
            self.close()
            raise
        self.variables = {v.name: v for v in self.md.modelVariables}

    @classmethod
    def opened(cls, stack, path, unzipdir=None, name: str | None = None) -> ExtractedFmu:
        """Extract `path` and register its removal on `stack` (an ExitStack) with signals
        only noted in between: a signal landing after the folder is made and before the
        stack holds it would leave the folder behind."""
        with signals.deferred():
            return stack.enter_context(cls(path, unzipdir, name))

    def instance(self, name: str) -> FmuInstance:
        return FmuInstance(self, name)

    def close(self) -> None:
        # a folder the caller gave is the caller's to remove
        if self._own_dir:
            shutil.rmtree(self.unzipdir, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class FmuInstance:
    """One instance of an extracted FMU. Values are read and written by name; a reader or
    writer for a fixed list of names (`reader`, `writer`) calls the FMI function fmpy
    loaded directly with buffers built once: fmpy's own getReal/doStep rebuild them and
    go through a logging wrapper on every call, and this runs every step."""

    def __init__(self, fmu: ExtractedFmu, name: str):
        self.fmu = fmu
        self.name = name
        self.errors: list[str] = []
        md = fmu.md
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=fmu.unzipdir,
                               modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        # the FMU's error messages are kept, so a refused call can say why; the ctypes
        # callbacks must outlive the instance
        self._callbacks = logging_callbacks(self._keep_error)
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=True)
        self._live = True

    def _keep_error(self, status: int, message: str) -> None:
        if status >= fmi2Error:
            self.errors.append(message)

    def why(self) -> str:
        return "; ".join(self.errors) or "no message"

    def variable(self, name: str):
        v = self.fmu.variables.get(name)
        if v is None:
            raise InputError(f"{self.name}.{name}", "the FMU has no variable of that name; check the name")
        return v

    def start(self, values: dict, start_s: float = 0.0, stop_s: float | None = None) -> None:
        """Set up the experiment, set `values` (name -> value, typed by the model
        description) in initialisation mode, and leave it."""
        s = self.slave
        try:
            s.setupExperiment(startTime=start_s, stopTime=stop_s)
            s.enterInitializationMode()
            for name, value in values.items():
                self.set(name, value)
            s.exitInitializationMode()
        except FMICallException as exc:
            raise SimulationError(self.name, f"{exc}: {self.why()}") from None

    def set(self, name: str, value) -> None:
        v = self.variable(name)
        vr = [v.valueReference]
        if v.type == "Real":
            self.slave.setReal(vr, [float(value)])
        elif v.type == "Integer":
            self.slave.setInteger(vr, [int(value)])
        elif v.type == "Boolean":
            self.slave.setBoolean(vr, [bool(value)])
        else:
            self.slave.setString(vr, [str(value)])

    def reader(self, names, kind: str = "Real"):
        """A function that returns the current values of `names` (all of one kind)."""
        vrs = [self.variable(n).valueReference for n in names]
        n = len(vrs)
        vr_buf = (fmi2ValueReference * n)(*vrs)
        val_buf = (_CTYPE[kind] * n)()
        get = getattr(self.slave.dll, f"fmi2Get{kind}")
        component = self.slave.component

        def read() -> list:
            status = get(component, vr_buf, n, val_buf)
            if status > fmi2Warning:
                raise SimulationError(self.name, f"fmi2Get{kind} failed: {self.why()}")
            return val_buf[:]

        return read

    def writer(self, names, kind: str = "Real"):
        """A function that sets `names` (all of one kind) to the values it is given."""
        vrs = [self.variable(n).valueReference for n in names]
        n = len(vrs)
        vr_buf = (fmi2ValueReference * n)(*vrs)
        ctype = _CTYPE[kind]
        set_ = getattr(self.slave.dll, f"fmi2Set{kind}")
        component = self.slave.component

        def write(values) -> None:
            status = set_(component, vr_buf, n, (ctype * n)(*values))
            if status > fmi2Warning:
                raise SimulationError(self.name, f"fmi2Set{kind} failed: {self.why()}")

        return write

    def stepper(self):
        """step() with the FMI function and the instance looked up once: what a loop
        calls every step."""
        do_step = self.slave.dll.fmi2DoStep
        component = self.slave.component

        def step(t_s: float, h_s: float) -> None:
            if do_step(component, t_s, h_s, fmi2True) > fmi2Warning:
                raise SimulationError(f"{self.name} at t = {t_s:g} s", f"fmi2DoStep refused: {self.why()}")

        return step

    def close(self) -> None:
        if not self._live:
            return
        self._live = False
        try:
            self.slave.terminate()
        except FMICallException:
            pass  # freeing is what matters now
        self.slave.freeInstance()

"""SIGINT and SIGTERM: noted at once, acted on where it is safe.

A plant FMU's doStep runs Python code under the FMI binding's C (fmi/shim): an exception
raised there by a signal handler comes back as a failed FMI call (fmi2Error), far from
where the signal was meant to land. So the handler installed here never raises while an
FMU call can be under way:

- inside `deferred()` (the stepper's loop, opening and closing plants, a whole cosim or
  export) it only notes the signal; the code there calls `check()` between steps, which
  raises `fmu_setm.errors.Interrupted`;
- outside it (parsing, building, the summary, the figures, waiting on a bus) it also
  raises `Interrupted` at once, so a command that is waiting or drawing ends promptly;
- once a signal has been noted, every later one is only noted: the cleanup that the
  first one started (flushing bus.log, freeing FMU instances, removing temp folders)
  is never cut short by a second Ctrl-C.

`Interrupted` is a KeyboardInterrupt, so code that cleans up on Ctrl-C does so on
SIGTERM too. The CLI turns it into one line and exit status 128 + signal number (130,
143). The library installs nothing by itself: `handling()` is the CLI's (and any
program's) choice; without it `check()` still honours a signal noted by a handler of
this module and is a no-op otherwise.
"""

from __future__ import annotations

import _thread
import contextlib
import signal
import sys
import threading
import time

from .errors import Interrupted

SIGNALS = (signal.SIGINT, signal.SIGTERM)
# a signal dropped inside a callback is delivered again after this long [s]: time for the
# callback to return
REDELIVERY_DELAY_S = 0.001

_pending: int | None = None      # the first signal noted, until reset()
_depth = 0                       # nesting of deferred()
_installed: dict[int, object] = {}   # signal -> the handler that was there before
_held = False                    # hold(): one deferral of its own, released by release()
_previous_unraisablehook = None  # sys.unraisablehook before install()


def _handler(signum, frame) -> None:
    global _pending
    first = _pending is None
    if first:
        _pending = signum
    if first and _depth == 0:
        raise Interrupted(signum)


def _unraisable(unraisable) -> None:
    """sys.unraisablehook while installed. A signal's handler runs wherever the main
    thread is, and that can be a callback whose exceptions Python only prints and drops
    (the garbage collector's callbacks, which Dask's distributed registers; a __del__):
    there Interrupted would end in an "Exception ignored in" traceback and nowhere else.
    It is delivered again instead, from another thread a moment later, so the handler
    runs again once the callback has returned (delivered from here, it would run inside
    this hook, whose exceptions are dropped too)."""
    global _pending
    exc = unraisable.exc_value
    if isinstance(exc, Interrupted) and exc.signum in SIGNALS and _installed:
        if _pending == exc.signum:
            _pending = None
        threading.Thread(target=_deliver, args=(exc.signum,), name="fmu-setm-signal", daemon=True).start()
        return
    (_previous_unraisablehook or sys.__unraisablehook__)(unraisable)


def _deliver(signum: int) -> None:
    time.sleep(REDELIVERY_DELAY_S)
    _thread.interrupt_main(signum)


def pending() -> int | None:
    """The signal noted and not yet reset (SIGINT, SIGTERM), else None."""
    return _pending


def check(step: int | None = None, t_s: float | None = None) -> None:
    """Raise Interrupted if a signal has been noted; step / t_s: the last step the
    caller completed and its simulation time, carried by the exception."""
    if _pending is not None:
        raise Interrupted(_pending, step=step, t_s=t_s)


def checked(progress=None, *, step_s: float | None = None, start_s: float = 0.0):
    """A progress(done, total) callable for a loop of steps that is not the stepper (the
    master for exported systems calls it after every step): it calls `progress` (if
    any), then acts on a noted signal there, between two steps. With step_s the
    interruption carries the simulation time of step `done`."""
    def step_done(done: int, total: int) -> None:
        if progress is not None:
            progress(done, total)
        if _pending is not None:
            check(step=done, t_s=None if step_s is None else start_s + done * step_s)
    return step_done


def reset() -> None:
    """Forget a noted signal (a new command in the same process)."""
    global _pending
    _pending = None


@contextlib.contextmanager
def deferred():
    """While inside, a signal is only noted (nestable); call check() where acting on it
    is safe. Leaving does not raise: the caller's next check() does (or the handler, on
    a signal that comes later, outside)."""
    global _depth
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1


def hold() -> None:
    """Only note signals until release() (idempotent): a program's imports and its
    exit, where an exception would end in a traceback."""
    global _held, _depth
    if not _held:
        _held = True
        _depth += 1


def release() -> None:
    """End hold() (idempotent)."""
    global _held, _depth
    if _held:
        _held = False
        _depth -= 1


def install() -> bool:
    """Put this module's handler on SIGINT and SIGTERM (main thread only; a signal that
    was set to be ignored stays ignored). Returns False where it cannot (not the main
    thread). Idempotent."""
    if threading.current_thread() is not threading.main_thread():
        return False
    for sig in SIGNALS:
        current = signal.getsignal(sig)
        # already ours; or ignored (a shell's background job ignores SIGINT, nohup
        # SIGHUP/SIGTERM-like setups): an ignored signal stays ignored
        if current is _handler or current is signal.SIG_IGN:
            continue
        _installed[sig] = current
        signal.signal(sig, _handler)
    global _previous_unraisablehook
    if _installed and sys.unraisablehook is not _unraisable:
        _previous_unraisablehook = sys.unraisablehook
        sys.unraisablehook = _unraisable
    return True


def ignore() -> None:
    """Ignore SIGINT and SIGTERM from now on (main thread only; elsewhere nothing was
    installed): for a process whose work is done and written, on its way out. The
    interpreter's finalisation puts SIG_DFL back on every signal with a Python handler,
    so a signal then would kill the process with it (exit -15, nothing said); an ignored
    signal stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def uninstall() -> None:
    """Put back the handlers install() replaced."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig, previous in list(_installed.items()):
        if signal.getsignal(sig) is _handler:
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        del _installed[sig]
    global _previous_unraisablehook
    if sys.unraisablehook is _unraisable:
        sys.unraisablehook = _previous_unraisablehook or sys.__unraisablehook__
    _previous_unraisablehook = None


@contextlib.contextmanager
def handling():
    """install() for the duration, then the previous handlers back. A signal noted
    before entering (install() called early, during imports) stays noted."""
    had = dict(_installed)
    install()
    try:
        yield
    finally:
        if not had:
            uninstall()


def exit_code(signum: int) -> int:
    """The shell's convention: 128 + the signal's number (SIGINT 130, SIGTERM 143)."""
    return 128 + int(signum)

"""What every Dask worker of a sweep gets: a plugin registered by the client (and run
again on each worker a nanny restarts).

A worker process runs many scenarios, one after the other. The plugin makes it fit for
that: SIGINT ignored (a Ctrl-C on the terminal reaches the whole process group; the
client alone decides what to cancel, and a run interrupted inside a plant FMU would
come back as an FMU error, a false failed row), the interpreter's teardown skipped at
exit (pythonfmu's C++ wrapper has been seen to corrupt the heap while a process that
loaded the FMUs exits, docs/method.md; every result has been sent by then), and the
worker's plant FMU folder removed when it closes.
"""

from __future__ import annotations

import atexit
import os
import signal
import socket
import sys
import threading

from distributed.diagnostics.plugin import WorkerPlugin

from .task import remove_worker_fmu_dir


def _hard_exit() -> None:
    remove_worker_fmu_dir()
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(0)


class SweepWorkerPlugin(WorkerPlugin):
    """client: (host, pid) of the client process; a worker living in that process (a
    cluster of threads, or a test's in-process worker) keeps its normal exit and SIGINT."""

    name = "fmu-setm-sweep"

    def __init__(self, client: tuple[str, int]):
        self.client = tuple(client)

    def setup(self, worker):
        if (socket.gethostname(), os.getpid()) == self.client:
            return
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        # atexit runs its handlers last-registered first: this one before the teardown
        atexit.register(_hard_exit)

    def teardown(self, worker):
        remove_worker_fmu_dir()

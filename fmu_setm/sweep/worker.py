"""What every Dask worker of a sweep gets: a plugin registered by the client (and run
again on each worker a nanny restarts).

A worker process runs many scenarios, one after the other. The plugin makes it fit for
that: SIGINT ignored (a Ctrl-C on the terminal reaches the whole process group; the
client alone decides what to cancel, and a run interrupted inside a plant FMU would
come back as an FMU error, a false failed row), and the worker's plant FMU folder
removed when it closes or its process exits.
"""

from __future__ import annotations

import atexit
import os
import signal
import socket
import threading

from distributed.diagnostics.plugin import WorkerPlugin

from .task import remove_worker_fmu_dir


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
        atexit.register(remove_worker_fmu_dir)

    def teardown(self, worker):
        remove_worker_fmu_dir()

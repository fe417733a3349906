"""Holding SIGINT and SIGTERM back while native libraries start up.

A KeyboardInterrupt raised while torch or another pybind11 extension is being imported or is calling
back into Python can escape through C++ frames, where pybind11 aborts the process (exit -6, core dump)
instead of letting the CLI report "interrupted". :func:`deferred_signals` blocks the two signals in the
calling thread for the duration (threads started inside inherit the mask); one that arrives meanwhile
stays pending and is delivered, to the usual Python handlers, the moment the block ends.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

DEFERRED = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def deferred_signals() -> Iterator[None]:
    """Block SIGINT and SIGTERM in the main thread while the body runs (a no-op in other threads and
    where ``pthread_sigmask`` does not exist)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, DEFERRED)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)

"""Holding SIGINT and SIGTERM back while native libraries start up.

A KeyboardInterrupt (or the CLI's SIGTERM ``SystemExit``) raised while torch or another extension is
being imported or is calling back into Python can escape through C/C++ frames: pybind11 aborts the
process (exit -6, core dump), and an extension module's initialisation turns it into an unrelated error
(measured: ``TypeError: expected a message argument`` from ``import ssl`` inside ``import torch``,
a traceback and exit 1 instead of "terminated", 143). :func:`deferred_signals` replaces the two signals'
Python handlers for the duration by one that only records the signal; when the block ends the handlers
are restored and the first recorded signal is delivered to its own handler (raising there, in plain
Python code).

Replacing the handler, not blocking the signal, is what holds: ``pthread_sigmask`` blocks a signal in the
calling thread only, and a ``kill`` reaches the process through any thread that has it unblocked (numpy's
and OpenCV's worker threads, started before the block), after which CPython runs the Python handler in the
main thread anyway, inside whatever it is importing.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

DEFERRED = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT and SIGTERM while the body runs, then deliver the first that arrived to its handler
    (a no-op outside the main thread, where handlers cannot be set; ignored signals stay ignored)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def hold(signum: int, frame: object) -> None:
        pending.append(signum)

    previous = {}
    for s in DEFERRED:
        handler = signal.getsignal(s)
        if handler in (signal.SIG_IGN, None):  # ignored (a background job's SIGINT) or not set from Python
            continue
        previous[s] = handler
        signal.signal(s, hold)
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if pending:
            first = pending[0]
            handler = previous[first]
            if callable(handler):
                handler(first, None)
            else:  # SIG_DFL: the default action, now that it is restored
                signal.raise_signal(first)

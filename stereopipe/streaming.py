"""Overlapped processing of a sequence: each step of the per-frame work runs in its own thread.

A sequence's frames go through the same steps one after another (decode, rectify, match, depth, cloud,
...). :class:`FrameStream` runs step ``k`` of frame ``i`` while step ``k + 1`` works on frame ``i - 1``:
one thread per step, joined by bounded queues, so at most ``depth`` frames wait between two steps. OpenCV,
numpy and torch release the GIL in their kernels, so the steps overlap on the cores there are.

Results come back in input order, each as a :class:`Job` holding its item, the last step's value or the
first exception a step raised (a failing frame skips its remaining steps; the others go on). An exception
from iterating the items themselves (a broken bag or video) ends the stream and is raised to the
consumer, as the plain loop would raise it. Leaving the ``with`` block (normally, by an exception or a
signal in the main thread) stops the threads and joins them: each ends once its current step returns, so
nothing of the stream runs after the block.

With ``overlap=False`` the same steps run one after another in the caller's thread: the sequential loop,
with the same results.

Example:
    >>> with FrameStream(range(3), [("double", lambda x: 2 * x), ("inc", lambda x: x + 1)]) as jobs:
    ...     print([job.value for job in jobs])
    [1, 3, 5]
"""

from __future__ import annotations

import os
import queue
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

T = TypeVar("T")
R = TypeVar("R")

#: a named step: ``(name, function)``; the function takes the previous step's value (the item, for the first)
Step = tuple[str, Callable[[Any], Any]]

_POLL_S = 0.1  # how often a waiting thread looks at the stop flag
_SENTINEL = object()  # never queued: the queue readers end on an _End


def usable_cpus() -> int:
    """How many CPUs this process may run on (its affinity mask; overlapping needs more than one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


@dataclass
class Job(Generic[T]):
    """One item on its way through the steps.

    Attributes:
        item: the input item (a :class:`~stereopipe.sources.FrameSource`, for a sequence).
        value: the last step's result (the item before the first step).
        error: the first exception a step raised on this item (then ``value`` is the last good value).
        step: the name of the step that raised ``error``.
    """

    item: T
    value: Any = None
    error: Exception | None = None
    step: str | None = None

    def run(self, name: str, fn: Callable[[Any], Any]) -> None:
        """Apply one step unless an earlier one failed (an ``Exception`` is kept in :attr:`error`)."""
        if self.error is not None:
            return
        try:
            self.value = fn(self.value)
        except Exception as exc:  # isolated to this item: the stream goes on
            self.error, self.step = exc, name


@dataclass(frozen=True)
class _End:
    """End of the stream; ``error`` set when iterating the items (or a thread) failed."""

    error: BaseException | None = None


class FrameStream(Generic[T]):
    """``with FrameStream(items, steps) as jobs: for job in jobs: ...`` (module docstring).

    Args:
        items: the inputs, iterated once, lazily (in the first step's thread when overlapping).
        steps: ``(name, function)`` pairs applied in order to each item.
        overlap: one thread per step (True) or everything in the caller's thread (False).
        depth: most items waiting between two steps (bounds the memory of queued frames).
    """

    def __init__(self, items: Iterable[T], steps: Sequence[Step], overlap: bool = True, depth: int = 1) -> None:
        if not steps:
            raise ValueError("FrameStream needs at least one step")
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self.items, self.steps, self.overlap, self.depth = items, list(steps), bool(overlap), int(depth)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._queues: list[queue.Queue] = []

    # -- context -----------------------------------------------------------------------------------------
    def __enter__(self) -> Iterator[Job[T]]:
        if not self.overlap:
            return self._sequential()
        self._queues = [queue.Queue(maxsize=self.depth) for _ in self.steps]
        for k, (name, _fn) in enumerate(self.steps):
            thread = threading.Thread(target=self._work, args=(k,), name=f"stereopipe-{name}", daemon=False)
            self._threads.append(thread)
        for thread in self._threads:
            thread.start()
        return self._results()

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close()

    def close(self) -> None:
        """Stop the threads and wait for each to finish its current step."""
        self._stop.set()
        for thread in self._threads:
            thread.join()
        self._threads.clear()

    # -- the plain loop ---------------------------------------------------------------------------------
    def _sequential(self) -> Iterator[Job[T]]:
        for item in self.items:
            job = Job(item, item)
            for name, fn in self.steps:
                job.run(name, fn)
            yield job

    # -- threads ----------------------------------------------------------------------------------------
    def _put(self, k: int, obj: Any) -> bool:
        """Put ``obj`` on queue ``k``; False when stopped first."""
        while not self._stop.is_set():
            try:
                self._queues[k].put(obj, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def _get(self, k: int) -> Any:
        """The next object of queue ``k``; an :class:`_End` when stopped first."""
        while not self._stop.is_set():
            try:
                return self._queues[k].get(timeout=_POLL_S)
            except queue.Empty:
                continue
        return _End()

    def _inputs(self) -> Iterator[Any]:
        """What the first step's thread takes: new jobs from the items, then an end marker."""
        try:
            iterator = iter(self.items)
        except BaseException as exc:
            yield _End(exc)
            return
        while True:
            try:
                item = next(iterator)
            except StopIteration:
                yield _End()
                return
            except BaseException as exc:  # iterating the input failed: the run fails, as the plain loop would
                yield _End(exc)
                return
            yield Job(item, item)

    def _work(self, k: int) -> None:
        name, fn = self.steps[k]
        source: Iterator[Any] = self._inputs() if k == 0 else iter(lambda: self._get(k - 1), _SENTINEL)
        try:
            for obj in source:
                if self._stop.is_set():
                    return
                if isinstance(obj, Job):
                    obj.run(name, fn)
                if not self._put(k, obj) or isinstance(obj, _End):
                    return
        except BaseException as exc:  # never a traceback from a thread: the consumer raises it
            self._put(k, _End(exc))

    def _results(self) -> Iterator[Job[T]]:
        last = len(self.steps) - 1
        while True:
            try:
                obj = self._queues[last].get(timeout=_POLL_S)
            except queue.Empty:
                if not any(t.is_alive() for t in self._threads) and self._queues[last].empty():
                    raise RuntimeError("the frame stream's threads ended without finishing the stream") from None
                continue
            if isinstance(obj, _End):
                if obj.error is not None:
                    raise obj.error
                return
            yield obj


def ordered_map(fn: Callable[[T], R], items: Iterable[T], workers: int = 2) -> Iterator[R]:
    """``fn`` over ``items`` in up to ``workers`` threads at once, the results in input order.

    The last stage of a stream (writing a frame's files: PNG/PLY encoding releases the GIL) can take two
    frames at a time this way. At most ``workers`` items are in flight, so memory stays bounded. With
    ``workers <= 1`` it is the plain ``map`` in the caller's thread. An exception raised by ``fn`` comes
    out at its item's turn; closing the generator early (or an exception in the consumer) waits for the
    calls already running and starts no more.
    """
    if workers <= 1:
        yield from map(fn, items)
        return
    pending: deque[Future[R]] = deque()
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="stereopipe-write") as pool:
        try:
            for item in items:
                pending.append(pool.submit(fn, item))
                if len(pending) >= workers:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:
            for future in pending:
                future.cancel()


__all__ = ["FrameStream", "Job", "Step", "ordered_map", "usable_cpus"]

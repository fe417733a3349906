"""The stage interface: a callable that fills fields of a `StereoFrame`."""

from __future__ import annotations

import time

from stereopipe.frame import StereoFrame


class Stage:
    """Base class of pipeline stages.

    Subclasses implement :meth:`run`, which reads the fields earlier stages filled and fills their
    own; calling the stage times :meth:`run` into ``frame.timings[self.name]``.
    """

    name: str = "stage"

    def run(self, frame: StereoFrame) -> StereoFrame:  # pragma: no cover - interface
        raise NotImplementedError

    def __call__(self, frame: StereoFrame) -> StereoFrame:
        t0 = time.perf_counter()
        out = self.run(frame)
        out.timings[self.name] = out.timings.get(self.name, 0.0) + time.perf_counter() - t0
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

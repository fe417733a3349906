"""The Ray engine: rows spread over :class:`~stereopipe.batch.worker.BatchWorker` actors of a Ray cluster.

Each actor builds its pipeline once (the network loaded once per actor) and processes the rows it is
given; each keeps at most :data:`IN_FLIGHT` rows queued, so a free actor takes the next row (rows of
uneven cost balance themselves). With ``--device cuda`` every actor asks Ray for one GPU, and Ray's
``CUDA_VISIBLE_DEVICES`` makes ``cuda`` that GPU; otherwise each asks for one CPU (Ray then gives its
torch one thread). Actors write their rows themselves: on a cluster of several machines the manifest's
paths and ``OUT`` must be the same paths on every node (a shared file system).

Without ``address`` (and no ``RAY_ADDRESS``) a Ray instance is started on this machine and stopped at the
end; a Ray already initialised in this process (``ray.init(...)`` by a script) is used as it is.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from stereopipe.batch.manifest import ManifestRow
from stereopipe.batch.worker import BatchWorker, error_text, row_entry
from stereopipe.config import ProcessConfig
from stereopipe.errors import ConfigError, InputError

#: rows queued per actor (one running, one waiting)
IN_FLIGHT = 2


def wants_gpu(config: ProcessConfig) -> bool:
    """True when the configuration runs a stage on CUDA (each actor then asks Ray for a GPU)."""
    return any(str(getattr(stage, "device", None) or "").startswith("cuda") for stage in config.pipeline.stages)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise InputError("--engine ray needs Ray: pip install 'stereopipe[ray]'") from None
    return ray


def _connect(ray: Any, address: str | None) -> bool:
    """Initialise Ray unless it already is; True when this call started it (and must stop it)."""
    if ray.is_initialized():
        return False
    options: dict[str, Any] = {"log_to_driver": False, "logging_level": logging.ERROR}
    if address is None and not os.environ.get("RAY_ADDRESS"):
        options["include_dashboard"] = False  # a local instance: no dashboard process
    sigterm = signal.getsignal(signal.SIGTERM)
    try:
        ray.init(address=address, **options)
    except (ConnectionError, TimeoutError, RuntimeError, ValueError) as exc:
        target = f"the Ray cluster at {address}" if address else "Ray"
        raise InputError(f"cannot connect to {target}: {' '.join(str(exc).split())}") from None
    finally:
        if threading.current_thread() is threading.main_thread() and sigterm is not None:
            signal.signal(signal.SIGTERM, sigterm)  # ray.init replaces it by its own; keep the CLI's (exit 143)
    return True


def run_ray(rows: Sequence[ManifestRow], out_dir: str, config: ProcessConfig,
            on_result: Callable[[dict[str, Any]], None], address: str | None = None,
            workers: int | None = None, fingerprints: Mapping[str, str | None] | None = None) -> dict[str, Any]:
    """Process ``rows`` on Ray actors (module docstring); ``on_result`` gets each row's entry as it is done.

    Args:
        address: the cluster (``ray start --head`` prints it; ``auto`` for the one on this machine).
        workers: how many actors [default: one per GPU with ``--device cuda``, else one per CPU of the
            cluster; never more than rows].
        fingerprints: each row's by name, recorded with its run (:meth:`BatchWorker.run`).

    Returns:
        ``{"workers": n, "ray_address": ...}`` for the summary.

    Raises:
        InputError: Ray is not installed, the cluster cannot be reached or has no GPU for ``--device cuda``.
        ConfigError: the actors cannot build the pipeline (the first actor's message).
    """
    ray = _import_ray()
    started = _connect(ray, address)
    actors: list[Any] = []
    try:
        resources = ray.cluster_resources()
        gpu = wants_gpu(config)
        if gpu and resources.get("GPU", 0) < 1:
            raise InputError("--device cuda: the Ray cluster has no GPU (ray status lists its resources)")
        default = int(resources.get("GPU", 0)) if gpu else int(resources.get("CPU", 1))
        n = max(1, min(workers or default, len(rows)))
        actor_class = ray.remote(BatchWorker).options(num_cpus=1, num_gpus=1 if gpu else 0)
        actors = [actor_class.remote(config) for _ in range(n)]
        for failure in ray.get([a.ready.remote() for a in actors]):
            if failure is not None:
                user, message = failure
                raise (ConfigError if user else RuntimeError)(message)
        _dispatch(ray, actors, rows, out_dir, on_result, fingerprints or {})
        return {"workers": n, "ray_address": ray.get_runtime_context().gcs_address}
    finally:
        for actor in actors:
            try:
                ray.kill(actor)
            except Exception:  # an actor already gone
                pass
        if started:
            ray.shutdown()


def _dispatch(ray: Any, actors: list[Any], rows: Sequence[ManifestRow], out_dir: str,
              on_result: Callable[[dict[str, Any]], None], fingerprints: Mapping[str, str | None]) -> None:
    """Keep every actor busy with up to :data:`IN_FLIGHT` rows until all rows are done. A row whose actor
    died is reported failed, and that actor gets no more rows."""
    todo = list(reversed(rows))
    pending: dict[Any, tuple[Any, ManifestRow]] = {}
    alive = list(actors)

    def submit(actor: Any) -> None:
        if todo:
            row = todo.pop()
            pending[actor.run.remote(row, out_dir, fingerprints.get(row.name))] = (actor, row)

    for actor in alive:
        for _ in range(IN_FLIGHT):
            submit(actor)
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)  # a timeout keeps Ctrl-C prompt
        for ref in done:
            actor, row = pending.pop(ref)
            try:
                entry = ray.get(ref)
            except ray.exceptions.RayError as exc:  # the actor died (its node lost, out of memory, ...)
                on_result({**row_entry(row), "status": "failed", "folder": None,
                           "error": f"the Ray worker died: {error_text(exc).splitlines()[0]}"})
                if actor in alive:
                    alive.remove(actor)
                continue
            on_result(entry)
            submit(actor)
        if not alive and todo:
            for row in reversed(todo):
                on_result({**row_entry(row), "status": "failed", "folder": None, "error": "no Ray worker left"})
            todo.clear()


__all__ = ["IN_FLIGHT", "run_ray", "wants_gpu"]

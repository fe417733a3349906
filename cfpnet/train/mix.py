"""Training data: sources mixed by weight into one deterministic, indexable stream.

Sample ``i`` of the stream is a pure function of ``(seed, i)``: a generator seeded with both picks
the source (by weight), the item (synthetic: a fresh scene seed; dataset: a random scene, with
replacement), the crop and the augmentation. So the data order is fixed by the step counter alone:
resuming at step ``s`` reproduces exactly what an uninterrupted run sees, with or without loader
workers, and under DDP each rank takes its own disjoint indices (:class:`StepBatchSampler`).

Samples follow the datasets' convention (``cfpnet.data.datasets.base``); the stream returns
training tensors: ``left``/``right`` ``3 x h x w`` float32 in [0, 1], ``disparity`` ``h x w``
float32 (NaN = no ground truth) and ``valid`` ``h x w`` bool, for a crop ``h x w``.
"""

from __future__ import annotations

import contextlib
import inspect
import random
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from cfpnet.errors import DatasetError
from cfpnet.train.config import SourceConfig

Sample = dict[str, Any]
Augment = Callable[..., Sample]


class Source(Protocol):
    """Something that draws one sample (dataset convention) with a given generator."""

    name: str

    def draw(self, rng: np.random.Generator) -> Sample: ...


# ------------------------------------------------------------------------------------ determinism


@contextlib.contextmanager
def seeded_globals(seed: int) -> Iterator[None]:
    """Seed torch / numpy / python global RNGs for the block and restore their previous states after.

    Makes code that draws from the global generators (an augmentation, a generator) a function of
    ``seed`` without disturbing the training loop's own random state.
    """
    np_state, py_state = np.random.get_state(), random.getstate()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        np.random.seed(seed % 2**32)
        random.seed(seed)
        try:
            yield
        finally:
            np.random.set_state(np_state)
            random.setstate(py_state)


def _call_seeded(fn: Callable[..., Any], rng: np.random.Generator, *args: Any, **kwargs: Any) -> Any:
    """Call ``fn``, passing ``rng`` (or a seed / torch generator) when its signature takes one, under
    :func:`seeded_globals` in every case."""
    seed = int(rng.integers(2**62))
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        params = {}
    if "rng" in params:
        kwargs["rng"] = np.random.default_rng(seed)
    elif "generator" in params:
        kwargs["generator"] = torch.Generator().manual_seed(seed)
    elif "seed" in params and "seed" not in kwargs:
        kwargs["seed"] = seed
    with seeded_globals(seed):
        return fn(*args, **kwargs)


# ---------------------------------------------------------------------------------------- sources


class DatasetSource:
    """Draw scenes of a finite dataset uniformly, with replacement."""

    def __init__(self, dataset: Dataset, name: str | None = None) -> None:
        if len(dataset) == 0:  # type: ignore[arg-type]
            raise DatasetError(f"{name or dataset}: the dataset holds no scene")
        self.dataset = dataset
        self.name = name or repr(dataset)

    def draw(self, rng: np.random.Generator) -> Sample:
        return self.dataset[int(rng.integers(len(self.dataset)))]  # type: ignore[arg-type]


class SyntheticSource:
    """Fresh procedural scenes (:mod:`cfpnet.data.synthetic`), each from a seed drawn from ``rng``.

    Args:
        generate: ``generate(seed) -> sample``; default the synthetic module's generator at ``size``.
        size: H W of the rendered scene (pixels).
        options: keyword options of the generator.
    """

    def __init__(
        self,
        size: tuple[int, int] | None = None,
        options: dict[str, Any] | None = None,
        generate: Callable[[int], Sample] | None = None,
        name: str = "synthetic",
    ) -> None:
        self.generate = generate or synthetic_generator(size, options or {})
        self.name = name

    def draw(self, rng: np.random.Generator) -> Sample:
        return self.generate(int(rng.integers(2**62)))


def synthetic_generator(size: tuple[int, int] | None, options: dict[str, Any]) -> Callable[[int], Sample]:
    """``seed -> sample`` of :class:`cfpnet.data.synthetic.SyntheticStereo`.

    Args:
        size: H W of the rendered scene (pixels); None keeps ``options``' or the generator's default.
        options: fields of :class:`cfpnet.data.synthetic.SyntheticConfig` (``max_disparity``,
            ``layers``, ``photometric``, ...).
    """
    from cfpnet.data.synthetic import SyntheticConfig, SyntheticStereo

    opts = dict(options)
    if size is not None:
        opts["height"], opts["width"] = int(size[0]), int(size[1])
    for key in ("layers", "gain", "gamma"):
        if key in opts and isinstance(opts[key], list):
            opts[key] = tuple(opts[key])
    try:
        scene_cfg = SyntheticConfig(**opts)
    except TypeError as exc:
        raise DatasetError(f"synthetic source options {options}: {exc}") from exc
    ds = SyntheticStereo(length=2**31, seed=0, config=scene_cfg)

    def generate(seed: int) -> Sample:
        return ds[int(seed)]

    return generate


def open_dataset(path: str, family: str | None = None, options: dict[str, Any] | None = None) -> Dataset:
    """A dataset folder or list file; its family detected from its files when ``family`` is None
    (a folder of several datasets becomes their concatenation)."""
    from cfpnet.data import detect

    if family is not None:
        if options:
            cls = detect._CLASSES.get(family)
            if cls is None:
                raise DatasetError(
                    f"{path}: unknown dataset family {family!r} (known: {', '.join(detect.LAYOUTS)})"
                )
            return cls(path, **options)
        return detect.open_layout(path, family)
    found, problems = detect.open_datasets([path])
    return found[0] if len(found) == 1 else torch.utils.data.ConcatDataset(found)


def build_source(
    cfg: SourceConfig, size: tuple[int, int] | None = None, synthetic_defaults: dict[str, Any] | None = None
) -> Source:
    """A :class:`Source` from its config entry.

    Args:
        size: scene size for a synthetic source without its own ``size`` (the trainer passes the crop).
        synthetic_defaults: generator options used where the entry sets none (e.g. ``max_disparity``).
    """
    if cfg.type == "synthetic":
        opts = {**(synthetic_defaults or {}), **cfg.options}
        return SyntheticSource(cfg.size or size, opts)
    ds = open_dataset(str(cfg.path), cfg.family, cfg.options)
    if cfg.mirrored:
        ds = with_mirrored(ds, f"{cfg.family or 'dataset'}:{cfg.path}")
    return DatasetSource(ds, name=f"{cfg.family or 'dataset'}:{cfg.path}" + (" (+ mirrored)" if cfg.mirrored else ""))


def with_mirrored(ds: Dataset, name: str) -> Dataset:
    """``ds`` followed by the mirrored pairs of its scenes that have right-view ground truth
    (:class:`cfpnet.data.mirror.MirroredScenes`); DatasetError when none has."""
    from cfpnet.data.mirror import mirrored_datasets

    mirrored = mirrored_datasets([ds])
    if not mirrored:
        raise DatasetError(f"{name}: mirrored: no scene has right-view ground truth to mirror")
    return torch.utils.data.ConcatDataset([ds, *mirrored])


# ------------------------------------------------------------------------------------ crop / tensors


def to_training_tensors(sample: Sample) -> Sample:
    """``left``/``right`` float32 [0, 1] ``3 x H x W``, ``disparity`` float32 ``H x W`` (NaN invalid),
    ``valid`` bool; other keys dropped. Accepts uint8 or float tensors or HWC numpy arrays."""
    out: Sample = {}
    for key in ("left", "right"):
        img = sample[key]
        if isinstance(img, np.ndarray):
            img = torch.from_numpy(
                np.ascontiguousarray(img.transpose(2, 0, 1) if img.ndim == 3 else img[None])
            )
        if img.ndim == 2:
            img = img[None]
        if img.shape[0] == 1:
            img = img.expand(3, -1, -1)
        img = img.float() / 255.0 if img.dtype == torch.uint8 else img.float()
        out[key] = img.contiguous()
    disp = torch.as_tensor(sample["disparity"]).float()
    valid = torch.as_tensor(sample["valid"]).bool() if "valid" in sample else torch.isfinite(disp)
    valid = valid & torch.isfinite(disp)
    out["disparity"] = torch.where(valid, disp, torch.full_like(disp, float("nan")))
    out["valid"] = valid
    return out


def random_crop(sample: Sample, crop: tuple[int, int], rng: np.random.Generator) -> Sample:
    """A random ``h x w`` window of training tensors; smaller images are padded (images with 0,
    disparity with NaN, valid with False) at the bottom/right."""
    h, w = crop
    H, W = sample["left"].shape[-2:]
    if H < h or W < w:
        ph, pw = max(0, h - H), max(0, w - W)
        pad = torch.nn.functional.pad
        sample = {
            "left": pad(sample["left"], (0, pw, 0, ph)),
            "right": pad(sample["right"], (0, pw, 0, ph)),
            "disparity": pad(sample["disparity"], (0, pw, 0, ph), value=float("nan")),
            "valid": pad(sample["valid"], (0, pw, 0, ph), value=False),
        }
        H, W = sample["left"].shape[-2:]
    y = int(rng.integers(H - h + 1))
    x = int(rng.integers(W - w + 1))
    return {k: v[..., y : y + h, x : x + w].contiguous() for k, v in sample.items()}


def default_augment(options: dict[str, Any] | None) -> Augment | None:
    """The photometric/occlusion augmentation of :mod:`cfpnet.data.augment` (crops are done here).

    ``options``: ``{"color_jitter": {...} | null, "occlude_right": {...} | null}``, each the keyword
    arguments of :class:`~cfpnet.data.augment.ColorJitter` / :class:`~cfpnet.data.augment.OccludeRight`
    (absent: their defaults; null: that step off). ``options=None``: no augmentation.
    """
    if options is None:
        return None
    from cfpnet.data import augment as aug

    unknown = sorted(set(options) - {"color_jitter", "occlude_right"})
    if unknown:
        raise DatasetError(f"data.augment: unknown key {unknown[0]!r}; expected color_jitter, occlude_right")
    steps: list[Callable[[Sample], Sample]] = []
    for key, cls in (("color_jitter", aug.ColorJitter), ("occlude_right", aug.OccludeRight)):
        opts = options.get(key, {})
        if opts is None:
            continue
        opts = {k: tuple(v) if isinstance(v, list) else v for k, v in dict(opts).items()}
        try:
            steps.append(cls(**opts))
        except TypeError as exc:
            raise DatasetError(f"data.augment.{key}: {exc}") from exc
    return aug.Compose(steps) if steps else None


# ----------------------------------------------------------------------------------------- stream


class MixedStream(Dataset):
    """An unbounded, indexable stream of training crops from weighted sources.

    Args:
        sources: the sources; ``weights`` their relative sampling weights (normalised here).
        crop: ``(h, w)`` of every sample.
        seed: the run's seed; sample ``i`` depends only on ``(seed, i)``.
        augment: optional ``augment(sample) -> sample`` on the cropped dataset-convention sample
            (a ``rng``/``generator``/``seed`` parameter is passed when it has one; the global RNGs are
            seeded per sample either way).
    """

    def __init__(
        self,
        sources: Sequence[Source],
        weights: Sequence[float],
        crop: tuple[int, int],
        seed: int,
        augment: Augment | None = None,
    ) -> None:
        if not sources or len(sources) != len(weights):
            raise DatasetError("MixedStream: expected one weight per source and at least one source")
        w = np.asarray(weights, dtype=np.float64)
        if not np.all(w > 0):
            raise DatasetError(f"MixedStream: weights must be positive, got {list(weights)}")
        self.sources = list(sources)
        self.probabilities = w / w.sum()
        self.crop = (int(crop[0]), int(crop[1]))
        self.seed = int(seed)
        self.augment = augment

    def __len__(self) -> int:
        return 2**62

    def source_of(self, index: int) -> int:
        """The source index that sample ``index`` comes from."""
        return int(
            np.random.default_rng([self.seed, int(index)]).choice(len(self.sources), p=self.probabilities)
        )

    def __getitem__(self, index: int) -> Sample:
        rng = np.random.default_rng([self.seed, int(index)])
        k = int(rng.choice(len(self.sources), p=self.probabilities))
        with seeded_globals(int(rng.integers(2**62))):  # in case a source also draws from global RNGs
            sample = self.sources[k].draw(rng)
        tensors = to_training_tensors(sample)
        tensors = random_crop(tensors, self.crop, rng)
        if self.augment is not None:
            tensors = to_training_tensors(_call_seeded(self.augment, rng, tensors))
        tensors["source"] = k
        return tensors


def collate(samples: Sequence[Sample]) -> Sample:
    """Stack training tensors: ``left``/``right`` B x 3 x h x w, ``disparity``/``valid`` B x h x w."""
    out = {k: torch.stack([s[k] for s in samples]) for k in ("left", "right", "disparity", "valid")}
    out["source"] = torch.tensor([int(s.get("source", 0)) for s in samples])
    return out


class StepBatchSampler(Sampler[list[int]]):
    """Index batches of the stream for optimizer steps ``start_step ..`` (infinite, rank-aware).

    Micro-batch ``m`` (of ``accumulate``) of step ``s`` on rank ``r`` of ``world`` holds the global
    sample indices ``((s * accumulate + m) * world + r) * batch_size + b`` for ``b < batch_size``: each
    rank sees disjoint samples, and the position is the step counter (nothing else to save).
    """

    def __init__(
        self,
        batch_size: int,
        start_step: int = 0,
        accumulate: int = 1,
        rank: int = 0,
        world_size: int = 1,
        end_step: int | None = None,
    ) -> None:
        self.batch_size, self.start_step, self.accumulate = batch_size, start_step, accumulate
        self.rank, self.world_size, self.end_step = rank, world_size, end_step

    def indices(self, step: int, micro: int) -> list[int]:
        base = ((step * self.accumulate + micro) * self.world_size + self.rank) * self.batch_size
        return list(range(base, base + self.batch_size))

    def __iter__(self) -> Iterator[list[int]]:
        step = self.start_step
        while self.end_step is None or step < self.end_step:
            for m in range(self.accumulate):
                yield self.indices(step, m)
            step += 1

    def __len__(self) -> int:
        if self.end_step is None:
            raise TypeError("an unbounded StepBatchSampler has no length")
        return (self.end_step - self.start_step) * self.accumulate

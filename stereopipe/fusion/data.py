"""Training data of the fusion model: both matchers and the features on dataset scenes, cached.

One ``.npz`` per scene under a cache folder holds the C x H x W features (float16), both candidates,
the ground truth (NaN = unknown), the scene's family and name and the fingerprint of the matchers that
made it (:func:`matchers_fingerprint`), so that training re-reads them in seconds instead of re-running
the network, and a scene cached with other SGM parameters or network weights is computed again.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from stereopipe.fusion.features import feature_names, fusion_features
from stereopipe.matchers.base import Matcher


@dataclass
class FusionScene:
    """One cached scene.

    Attributes:
        features: C x H x W float32.
        net, sgm: H x W float32 candidates (px, NaN-free).
        gt: H x W float32 ground-truth disparity (px), NaN where unknown.
        name, family: the scene's identity.
        coarse: H x W float32 third candidate, SGM at half resolution (px, NaN-free), for a gate
            (:mod:`stereopipe.fusion.weights`); None otherwise.
    """

    features: np.ndarray
    net: np.ndarray
    sgm: np.ndarray
    gt: np.ndarray
    name: str
    family: str
    coarse: np.ndarray | None = None


def scene_inputs(sample: dict[str, Any], net: Matcher, sgm: Matcher, candidates: int = 2) -> FusionScene:
    """Run both matchers (and, for ``candidates=3``, SGM at half resolution) on a dataset sample (search
    bound as ``stereopipe eval`` chooses it)."""
    from stereopipe.evaluate import _as_rgb, choose_max_disparity

    left, right = _as_rgb(sample["left"]), _as_rgb(sample["right"])
    from stereopipe.fusion.matcher import run_candidates

    ndisp, _ = choose_max_disparity(sample)
    a, b, _ = run_candidates(net, sgm, left, right, None, ndisp)
    top = int(b.info["min_disparity"]) + int(b.info["num_disparities"])
    coarse = None
    if candidates == 3:
        from stereopipe.fusion.coarse import coarse_sgm

        coarse = coarse_sgm(sgm, left, right, top)
    feats, cand = fusion_features(left, right, a, b, top, coarse)
    gt = np.asarray(sample["disparity"], dtype=np.float32).copy()
    valid = np.asarray(sample["valid"]).astype(bool) & np.isfinite(gt)
    gt[~valid] = np.nan
    meta = sample["meta"]
    return FusionScene(feats, cand.net, cand.sgm, gt, str(meta["name"]), str(meta["family"]), cand.coarse)


class SyntheticScenes:
    """``count`` scenes of the realistic synthetic generator (:mod:`cfpnet.data.synthetic`) as a dataset
    for the fusion's training: exact ground truth on every pixel, occlusions and the left strip whose match
    leaves the right image included, which the real training families (KITTI 2012's ``disp_noc``) lack.

    Args:
        count: number of scenes; ``seed``: the generator's base seed.
        size: (height, width) px; ``max_disparity``: the scenes' largest disparity (px).
        road_prob: share of road layouts (a ground plane up to ``max_disparity`` at the bottom row).
    """

    family = "synthetic"

    def __init__(self, count: int, seed: int = 0, size: tuple[int, int] = (368, 1232),
                 max_disparity: float = 192.0, road_prob: float = 1.0) -> None:
        from cfpnet.data.synthetic import SyntheticConfig, SyntheticStereo

        h, w = size
        config = SyntheticConfig(height=h, width=w, max_disparity=max_disparity, style="realistic",
                                 road_prob=road_prob)
        self.stream = SyntheticStereo(length=count, seed=seed, config=config)
        tag = f"s{seed}_{h}x{w}_d{max_disparity:g}_r{road_prob:g}"
        self.scenes = [SimpleNamespace(name=f"{tag}_{i}") for i in range(count)]

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int) -> dict[str, Any]:
        sample = self.stream[index]
        sample["meta"].update(name=self.scenes[index].name, family=self.family)
        return sample


def relight(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``image`` (H x W x 3 uint8, or a 3 x H x W tensor in [0, 1]) as another exposure and lighting would
    show it: gamma 0.6-1.6, gain 0.6-1.4 and a smooth illumination field of ±40 % (same type back)."""
    arr = image.numpy() if hasattr(image, "numpy") else np.asarray(image)
    chw = arr.ndim == 3 and arr.shape[0] == 3 and arr.shape[2] != 3
    x = arr.transpose(1, 2, 0) if chw else arr
    x = x.astype(np.float32) / (255.0 if x.dtype == np.uint8 else 1.0)
    h, w = x.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    field = 1 + 0.4 * np.sin(xx / w * rng.uniform(1, 4) + rng.uniform(0, 6)) * np.cos(yy / h * rng.uniform(1, 3))
    y = np.clip((x ** rng.uniform(0.6, 1.6)) * rng.uniform(0.6, 1.4) * field[..., None], 0.0, 1.0)
    if arr.dtype == np.uint8:
        y = np.rint(y * 255.0).astype(np.uint8)
    y = y.transpose(2, 0, 1) if chw else y
    if hasattr(image, "numpy"):
        import torch

        return torch.from_numpy(np.ascontiguousarray(y)).to(image.dtype)
    return np.ascontiguousarray(y.astype(arr.dtype))


class RelitScenes:
    """The scenes of ``dataset`` with the right view relit (:func:`relight`, drawn per scene from ``seed``
    and the scene's index): pairs whose views differ in exposure and lighting, for the fusion to learn
    where SGM's photometric choice and the network hold up. Family ``<family>+relit``.
    """

    def __init__(self, dataset: Any, seed: int = 0) -> None:
        self.dataset, self.seed = dataset, seed
        self.family = f"{getattr(dataset, 'family', 'scenes')}+relit"
        names = [getattr(sc, "name", str(i)) for i, sc in enumerate(getattr(dataset, "scenes", range(len(dataset))))]
        self.scenes = [SimpleNamespace(name=f"{n}~relit{seed}") for n in names]

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int) -> dict[str, Any]:
        sample = dict(self.dataset[index])
        sample["right"] = relight(sample["right"], np.random.default_rng([self.seed, index]))
        sample["meta"] = {**sample["meta"], "name": self.scenes[index].name, "family": self.family}
        return sample


def source_label(family: str, name: str) -> str:
    """``family/name`` of the dataset scene a training scene comes from: a :class:`RelitScenes` copy
    (``family+relit/name~relitN``) names its original, so that ``--exclude`` leaves both out."""
    return f"{family.split('+')[0]}/{name.split('~')[0]}"


def matchers_fingerprint(net: Matcher, sgm: Matcher, candidates: int = 2) -> str:
    """A short hash of what a cached scene depends on: the SGM parameters, the network's weights (their
    tensors' SHA-256, else the file's), precision and soft-argmin window, and the feature list (which
    says how many candidates)."""
    import dataclasses
    import json

    from stereopipe.hashing import file_sha256, tensors_sha256

    weights = Path(str(getattr(net, "weights", "")))
    params = getattr(sgm, "params", None)
    made_of = {
        "sgm": dataclasses.asdict(params) if dataclasses.is_dataclass(params) else repr(sgm),
        "network": (tensors_sha256(weights) or file_sha256(weights)) if weights.is_file() else repr(net),
        "dtype": str(getattr(net, "dtype", "")),
        "features": list(feature_names(candidates)),
    }
    if getattr(net, "regression_radius", None) is not None:  # (absent: the keys of caches made before it)
        made_of["regression_radius"] = net.regression_radius
    return hashlib.sha1(json.dumps(made_of, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _cache_path(cache: Path, family: str, name: str, candidates: int = 2) -> Path:
    """A scene's file; one cached with the third candidate (for a gate) ends in ``__c3`` (both kinds share a
    cache folder)."""
    tag = hashlib.sha1(f"{family}/{name}".encode()).hexdigest()[:8]
    kind = "" if candidates == 2 else f"__c{candidates}"
    return cache / f"{family}__{str(name).replace('/', '_')}__{tag}{kind}.npz"


def _cached_source(path: Path) -> str:
    """The fingerprint a cached scene was made with ("" for caches older than the fingerprint)."""
    with np.load(path) as z:
        return str(z["source"]) if "source" in z.files else ""


def cached_scenes(
    datasets: Iterable[Any], net: Matcher, sgm: Matcher, cache: str | Path, log: Any = print,
    candidates: int = 2,
) -> list[FusionScene]:
    """Every scene of ``datasets`` as :class:`FusionScene`, computed once and kept in ``cache`` (again
    when the cached file was made by matchers of another :func:`matchers_fingerprint`)."""
    from stereopipe.evaluate import iter_loaders

    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    source = matchers_fingerprint(net, sgm, candidates)
    names = feature_names(candidates)
    out: list[FusionScene] = []
    for label, load in iter_loaders(list(datasets)):
        sample = None
        family, _, name = label.partition("/") if "/" in label else ("", "", label)
        path = _cache_path(cache, family, name, candidates)
        if not path.exists() or _cached_source(path) != source:
            stale = path.exists()
            sample = load()
            scene = scene_inputs(sample, net, sgm, candidates)
            extra = {} if scene.coarse is None else {"coarse": scene.coarse}
            # written whole under another name, then renamed: a process reading the cache beside this one
            # (two members trained in parallel) sees the old file or the new one, never half of one
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            try:
                with open(tmp, "wb") as f:
                    np.savez(f, features=scene.features.astype(np.float16), net=scene.net, sgm=scene.sgm,
                             gt=scene.gt, name=scene.name, family=scene.family,
                             feature_names=np.array(names), source=source, **extra)
                os.replace(tmp, path)
            finally:
                tmp.unlink(missing_ok=True)
            log(f"cached {label}" + (" (its cache was made by other matchers)" if stale else ""))
        z = np.load(path)
        if tuple(z["feature_names"].tolist()) != names:
            raise ValueError(f"{path}: cached with other features; delete the cache folder")
        out.append(FusionScene(z["features"].astype(np.float32), z["net"], z["sgm"], z["gt"],
                               str(z["name"]), str(z["family"]), z["coarse"] if "coarse" in z.files else None))
    return out

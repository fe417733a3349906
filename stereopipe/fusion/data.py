"""Training data of the fusion model: both matchers and the features on dataset scenes, cached.

One ``.npz`` per scene under a cache folder holds the C x H x W features (float16), both candidates,
the ground truth (NaN = unknown) and the scene's family and name, so that training re-reads them in
seconds instead of re-running the network.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stereopipe.fusion.features import FEATURE_NAMES, fusion_features
from stereopipe.matchers.base import Matcher


@dataclass
class FusionScene:
    """One cached scene.

    Attributes:
        features: C x H x W float32.
        net, sgm: H x W float32 candidates (px, NaN-free).
        gt: H x W float32 ground-truth disparity (px), NaN where unknown.
        name, family: the scene's identity.
    """

    features: np.ndarray
    net: np.ndarray
    sgm: np.ndarray
    gt: np.ndarray
    name: str
    family: str


def scene_inputs(sample: dict[str, Any], net: Matcher, sgm: Matcher) -> FusionScene:
    """Run both matchers on a dataset sample (search bound as ``stereopipe eval`` chooses it)."""
    from stereopipe.evaluate import _as_rgb, choose_max_disparity

    left, right = _as_rgb(sample["left"]), _as_rgb(sample["right"])
    from stereopipe.fusion.matcher import run_candidates

    ndisp, _ = choose_max_disparity(sample)
    a, b, _ = run_candidates(net, sgm, left, right, None, ndisp)
    top = int(b.info["min_disparity"]) + int(b.info["num_disparities"])
    feats, cand = fusion_features(left, right, a, b, top)
    gt = np.asarray(sample["disparity"], dtype=np.float32).copy()
    valid = np.asarray(sample["valid"]).astype(bool) & np.isfinite(gt)
    gt[~valid] = np.nan
    meta = sample["meta"]
    return FusionScene(feats, cand.net, cand.sgm, gt, str(meta["name"]), str(meta["family"]))


def _cache_path(cache: Path, family: str, name: str) -> Path:
    tag = hashlib.sha1(f"{family}/{name}".encode()).hexdigest()[:8]
    return cache / f"{family}__{str(name).replace('/', '_')}__{tag}.npz"


def cached_scenes(
    datasets: Iterable[Any], net: Matcher, sgm: Matcher, cache: str | Path, log: Any = print
) -> list[FusionScene]:
    """Every scene of ``datasets`` as :class:`FusionScene`, computed once and kept in ``cache``."""
    from stereopipe.evaluate import iter_loaders

    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    out: list[FusionScene] = []
    for label, load in iter_loaders(list(datasets)):
        sample = None
        family, _, name = label.partition("/") if "/" in label else ("", "", label)
        path = _cache_path(cache, family, name)
        if not path.exists():
            sample = load()
            scene = scene_inputs(sample, net, sgm)
            np.savez(path, features=scene.features.astype(np.float16), net=scene.net, sgm=scene.sgm,
                     gt=scene.gt, name=scene.name, family=scene.family,
                     feature_names=np.array(FEATURE_NAMES))
            log(f"cached {label}")
        z = np.load(path)
        if tuple(z["feature_names"].tolist()) != FEATURE_NAMES:
            raise ValueError(f"{path}: cached with other features; delete the cache folder")
        out.append(FusionScene(z["features"].astype(np.float32), z["net"], z["sgm"], z["gt"],
                               str(z["name"]), str(z["family"])))
    return out

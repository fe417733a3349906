"""Training the fusion model on cached scenes of the training families.

Losses per pixel with ground truth ``g`` (candidates ``n`` network, ``s`` SGM, errors ``e_n, e_s``):

- selection: binary cross-entropy of ``select`` against ``e_n < e_s``, weighted by
  ``min(|e_n - e_s|, 4) / 4`` (pixels where the two are equally good or bad teach nothing);
- refinement: smooth L1 of ``chosen + residual - g`` where the (predicted, hard) choice is within
  3 px of the truth;
- confidence: binary cross-entropy of ``confidence`` against ``|final - g| <= confidence_px``.

A **gate** (``--gate-of MODEL``; :mod:`stereopipe.fusion.weights`) is trained the same way on the
features with the third candidate, its two candidates being SGM at half resolution (in the network's
place) and SGM, on the pixels where ``MODEL`` takes SGM only.

Random crops of ``crop`` px, Adam with a cosine decay. Deterministic for a seed.

    python -m stereopipe.fusion.train --data ../shared/data/middlebury2005_2006 \\
        --cache runs/fusion_cache --out stereopipe/fusion/weights/fusion.safetensors
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from stereopipe.errors import MatcherError
from stereopipe.fusion.data import FusionScene
from stereopipe.fusion.features import FEATURE_NAMES, feature_names
from stereopipe.fusion.matcher import NETWORK_REGRESSION_KEY
from stereopipe.fusion.model import FusionModel, FusionModelConfig


@dataclass
class FusionTrainConfig:
    """Optimisation settings of :func:`train_fusion`."""

    steps: int = 1500
    batch: int = 8
    crop: int = 128
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    residual_weight: float = 0.5
    confidence_weight: float = 0.5
    #: "gap": selection weighted by min(|e_n - e_s|, 4) / 4; "bad2": weight 1 where exactly one candidate
    #: is within 2 px (the pixels that decide bad-2) plus 0.1 x the gap weight elsewhere
    select_weighting: str = "gap"
    #: family -> relative sampling weight (1.0 for a family not named): how often its crops are drawn
    family_weights: dict[str, float] = field(default_factory=dict)


def _crop(scene: FusionScene, size: int, rng: np.random.Generator) -> tuple[np.ndarray, ...] | None:
    c, h, w = scene.features.shape
    ch, cw = min(size, h), min(size, w)
    for _ in range(10):
        y = int(rng.integers(0, h - ch + 1))
        x = int(rng.integers(0, w - cw + 1))
        gt = scene.gt[y:y + ch, x:x + cw]
        if np.isfinite(gt).mean() > 0.05:
            sl = (slice(y, y + ch), slice(x, x + cw))
            return scene.features[:, sl[0], sl[1]], scene.net[sl], scene.sgm[sl], gt
    return None


def _batch(scenes: Sequence[FusionScene], weights: np.ndarray, cfg: FusionTrainConfig,
           rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
    items = []
    while len(items) < cfg.batch:
        s = scenes[int(rng.choice(len(scenes), p=weights))]
        got = _crop(s, cfg.crop, rng)
        if got is not None and got[0].shape[1:] == (cfg.crop, cfg.crop):
            items.append(got)
    return tuple(torch.from_numpy(np.stack([it[k] for it in items])) for k in range(4))


def fusion_losses(model: FusionModel, feats: torch.Tensor, net: torch.Tensor, sgm: torch.Tensor,
                  gt: torch.Tensor, cfg: FusionTrainConfig) -> dict[str, torch.Tensor]:
    """The three losses of the module docstring on one batch (features B x C x H x W, maps B x H x W)."""
    select, residual, conf = (t[:, 0] for t in model(feats))
    valid = torch.isfinite(gt)
    g = torch.nan_to_num(gt)
    e_n, e_s = (net - g).abs(), (sgm - g).abs()
    target = (e_n < e_s).float()
    w_sel = (e_n - e_s).abs().clamp(max=4.0) / 4.0
    if cfg.select_weighting == "bad2":
        w_sel = ((e_n <= 2.0) ^ (e_s <= 2.0)).float() + 0.1 * w_sel
    w_sel = w_sel * valid
    l_sel = (F.binary_cross_entropy_with_logits(select, target, reduction="none") * w_sel).sum() \
        / w_sel.sum().clamp(min=1.0)
    chosen = torch.where(select.detach() > 0, net, sgm)
    final = chosen + residual
    near = valid & ((chosen - g).abs() < 3.0)
    l_res = F.smooth_l1_loss(final[near], g[near]) if near.any() else final.sum() * 0
    ok = ((final.detach() - g).abs() <= model.config.confidence_px).float()
    l_conf = F.binary_cross_entropy_with_logits(conf[valid], ok[valid]) if valid.any() else conf.sum() * 0
    total = l_sel + cfg.residual_weight * l_res + cfg.confidence_weight * l_conf
    return {"total": total, "select": l_sel, "residual": l_res, "confidence": l_conf}


def gate_scenes(scenes: Sequence[FusionScene], model: FusionModel) -> list[FusionScene]:
    """The training scenes of a gate for ``model``: scenes cached with the third candidate, as pairs
    (coarse SGM, SGM) with the ground truth kept only where ``model`` takes SGM."""
    out = []
    for sc in scenes:
        if sc.coarse is None:
            raise ValueError(f"{sc.family}/{sc.name}: cached without the third candidate")
        with torch.inference_mode():
            select = model(torch.from_numpy(sc.features[: len(FEATURE_NAMES)])[None])[0][0, 0].numpy()
        gt = np.where(select <= 0, sc.gt, np.nan).astype(np.float32)
        out.append(FusionScene(sc.features, sc.coarse, sc.sgm, gt, sc.name, sc.family))
    return out


def parse_family_weights(items: Sequence[str]) -> dict[str, float]:
    """``["synthetic=0.3", ...]`` -> ``{"synthetic": 0.3}``; ValueError (naming the item) unless each
    is FAMILY=W with a finite W >= 0."""
    out: dict[str, float] = {}
    for item in items:
        family, sep, value = item.partition("=")
        try:
            weight = float(value)
        except ValueError:
            weight = math.nan
        if not (sep and family and math.isfinite(weight) and weight >= 0):
            raise ValueError(f"--family-weight: expected FAMILY=W with a number W >= 0, got {item!r}")
        out[family] = weight
    return out


def parse_synthetic_size(text: str) -> tuple[int, int]:
    """``"368x1232"`` -> ``(368, 1232)``; ValueError (naming the option) unless HxW of at least 32x32."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--synthetic-size: expected HxW, got {text}") from None
    if h < 32 or w < 32:
        raise ValueError(f"--synthetic-size: at least 32x32, got {text}")
    return h, w


def sampling_weights(scenes: Sequence[FusionScene], family_weights: dict[str, float] | None = None) -> np.ndarray:
    """Probability of drawing each scene: its family's weight (1 unless ``family_weights`` names it),
    shared equally by the family's scenes, normalised to sum 1."""
    fam = [s.family for s in scenes]
    counts = {f: fam.count(f) for f in set(fam)}
    share = {f: float((family_weights or {}).get(f, 1.0)) for f in counts}
    if not all(math.isfinite(w) and w >= 0 for w in share.values()) or sum(share.values()) <= 0:
        raise ValueError(f"family weights must be >= 0 and not all 0, got {share}")
    weights = np.array([share[f] / counts[f] for f in fam])
    return weights / weights.sum()


def train_fusion(scenes: Sequence[FusionScene], cfg: FusionTrainConfig | None = None,
                 model_config: FusionModelConfig | None = None, log=print) -> FusionModel:
    """Train a :class:`FusionModel` on cached scenes; each family weighs equally in the sampling, or as
    ``cfg.family_weights`` says (then shared equally by its scenes)."""
    cfg = cfg or FusionTrainConfig()
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    model = FusionModel(model_config or FusionModelConfig(in_channels=len(FEATURE_NAMES)))
    weights = sampling_weights(scenes, cfg.family_weights)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: 0.5 * (1 + math.cos(math.pi * min(i, cfg.steps) / cfg.steps)))
    t0 = time.perf_counter()
    run: dict[str, float] = {}
    for step in range(1, cfg.steps + 1):
        feats, net, sgm, gt = _batch(scenes, weights, cfg, rng)
        losses = fusion_losses(model, feats, net, sgm, gt, cfg)
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        opt.step()
        sched.step()
        for k, v in losses.items():
            run[k] = 0.95 * run.get(k, float(v.detach())) + 0.05 * float(v.detach())
        if step % 100 == 0 or step == cfg.steps:
            log(f"step {step}/{cfg.steps} " + " ".join(f"{k} {v:.4f}" for k, v in run.items())
                + f" ({time.perf_counter() - t0:.0f} s)")
    return model.eval()


def main(argv: Sequence[str] | None = None) -> int:
    from cfpnet.data.detect import open_datasets
    from cfpnet.hub import resolve_weights
    from stereopipe.fusion.data import cached_scenes, source_label
    from stereopipe.fusion.matcher import default_candidate_matchers
    from stereopipe.fusion.weights import GATE_PREFIX, merge_fusion_weights, save_fusion_weights
    from stereopipe.hashing import file_sha256, tensors_sha256

    p = argparse.ArgumentParser(prog="python -m stereopipe.fusion.train", description=__doc__.split("\n")[0])
    p.add_argument("--data", nargs="+", help="training dataset folders")
    p.add_argument("--cache", help="folder for the per-scene feature cache")
    p.add_argument("--merge", nargs="+", metavar="MODEL",
                   help="instead of training: write --out as the averaged ensemble of these fusion models")
    p.add_argument("--gate", nargs="+", metavar="GATE", default=None,
                   help="with --merge: also store these gates (trained by --gate-of on the merged model), averaged")
    p.add_argument("--scale", type=int, choices=(1, 2), default=1,
                   help="run the model on 2x2-averaged features (2; outputs interpolated back) or not (1) [1]")
    p.add_argument("--gate-of", metavar="MODEL", default=None,
                   help="train a gate for this fusion model: where it takes SGM, SGM or SGM at half resolution "
                        "(stereopipe.fusion.coarse); the scenes are cached with that third candidate")
    p.add_argument("--out", required=True, help="the .safetensors file to write")
    p.add_argument("--steps", type=int, default=FusionTrainConfig.steps)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--width", type=int, default=FusionModelConfig.width, help="hidden channels of the model")
    p.add_argument("--dilations", type=int, nargs="+", default=list(FusionModelConfig.dilations),
                   help="dilation of each 3x3 layer (their count is the depth) [1 2 4 8]")
    p.add_argument("--select-weighting", choices=("gap", "bad2"), default=FusionTrainConfig.select_weighting,
                   help="how pixels weigh in the selection loss (FusionTrainConfig.select_weighting)")
    p.add_argument("--synthetic", type=int, default=0, metavar="N",
                   help="also N scenes of the realistic synthetic generator (family 'synthetic': exact ground "
                        "truth with occlusions and the left border strip)")
    p.add_argument("--synthetic-size", default="368x1232", metavar="HxW", help="their size [368x1232]")
    p.add_argument("--synthetic-seed", type=int, default=0, help="their generator's seed [0]")
    p.add_argument("--synthetic-road", type=float, default=1.0, metavar="P",
                   help="share of road layouts among them [1.0]")
    p.add_argument("--relit", action="store_true",
                   help="also each real training scene with its right view relit (family '<family>+relit': "
                        "another exposure, gamma and a smooth illumination field)")
    p.add_argument("--mirrored", action="store_true",
                   help="also each real training scene with right-view ground truth as its mirrored pair "
                        "(cfpnet.data.mirror: the views flipped and swapped; same family, '<name>~mirrored')")
    p.add_argument("--family-weight", nargs="*", default=[], metavar="FAMILY=W",
                   help="relative sampling weight of a family (default 1 each), e.g. synthetic=0.3")
    p.add_argument("--exclude", nargs="*", default=[],
                   help="scenes (family/name) left out, e.g. for cross-validation")
    p.add_argument("--network-regression-radius", default="full", metavar="R",
                   help="the network's soft-argmin window the model learns from: an integer (bins around the "
                        "argmax) or 'full' (all bins; the shipped model's) [full]")
    args = p.parse_args(argv)
    if args.merge:
        try:
            merge_fusion_weights(args.merge, args.out, gates=args.gate)
        except MatcherError as exc:
            p.error(str(exc))
        gates = f", {len(args.gate)} gates" if args.gate else ""
        print(f"wrote {args.out} ({len(args.merge)} models merged{gates})")
        return 0
    if args.gate:
        p.error("--gate goes with --merge")
    base = None
    if args.gate_of:
        from stereopipe.fusion.weights import load_fusion_model

        try:
            base, _ = load_fusion_model(args.gate_of)
        except MatcherError as exc:
            p.error(f"--gate-of: {exc}")
    if not (args.data and args.cache):
        p.error("--data and --cache are needed to train")
    if args.width < 1 or not args.dilations or min(args.dilations) < 1:
        p.error("--width and --dilations: positive integers")
    try:  # before any data is read
        family_weights = parse_family_weights(args.family_weight)
        h, w = parse_synthetic_size(args.synthetic_size)
    except ValueError as exc:
        p.error(str(exc))
    try:
        from stereopipe.matchers.cfpnet import parse_regression_radius

        r = args.network_regression_radius
        network_radius = parse_regression_radius(int(r) if r.lstrip("-").isdigit() else r)
    except MatcherError as exc:
        p.error(f"--network-regression-radius: {exc}")
    if args.threads:
        torch.set_num_threads(args.threads)
    datasets, _ = open_datasets(args.data)
    if args.mirrored:
        from cfpnet.data.mirror import mirrored_datasets

        datasets = [*datasets, *mirrored_datasets(datasets)]
    if args.relit:
        from stereopipe.fusion.data import RelitScenes

        datasets = [*datasets, *(RelitScenes(d) for d in datasets)]
    if args.synthetic:
        from stereopipe.fusion.data import SyntheticScenes

        datasets = [*datasets, SyntheticScenes(args.synthetic, seed=args.synthetic_seed, size=(h, w),
                                               road_prob=args.synthetic_road)]
    net, sgm = default_candidate_matchers()
    net.regression_radius = network_radius
    candidates = 3 if base is not None else 2  # a gate reads the scenes with the third candidate
    scenes = cached_scenes(datasets, net, sgm, args.cache, candidates=candidates)
    excluded = set(args.exclude)  # a relit copy goes with its scene
    scenes = [s for s in scenes if source_label(s.family, s.name) not in excluded]
    unknown = sorted(set(family_weights) - {s.family for s in scenes})
    if unknown:
        p.error(f"--family-weight: no training scenes of {', '.join(unknown)} "
                f"(families: {', '.join(sorted({s.family for s in scenes}))})")
    try:
        sampling_weights(scenes, family_weights)
    except ValueError as exc:
        p.error(f"--family-weight: {exc}")
    features = feature_names(candidates)
    if base is not None:
        scenes = gate_scenes(scenes, base)
    model = train_fusion(scenes, FusionTrainConfig(steps=args.steps, seed=args.seed,
                                                   select_weighting=args.select_weighting,
                                                   family_weights=family_weights),
                         FusionModelConfig(in_channels=len(features), width=args.width,
                                           dilations=tuple(args.dilations), scale=args.scale))
    network = resolve_weights(None)
    command = "python -m stereopipe.fusion.train " + " ".join(argv if argv is not None else sys.argv[1:])
    save_fusion_weights(model, args.out, {
        "trained_on": sorted({f"{s.family}/{s.name}" for s in scenes}), "steps": args.steps, "seed": args.seed,
        "select_weighting": args.select_weighting, "family_weights": family_weights,
        "network_weights": network.name, "network_sha256": file_sha256(network),
        "network_tensors_sha256": tensors_sha256(network), "sgm_params": dataclasses.asdict(sgm.params),
        NETWORK_REGRESSION_KEY: "full" if net.regression_radius is None else net.regression_radius,
        "command": command,
        **({"role": "gate", "base_tensors_sha256": tensors_sha256(args.gate_of, skip_prefix=GATE_PREFIX)}
           if base is not None else {})}, features=features)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

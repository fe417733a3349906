"""The fusion stage's cost against the network's, at 384x1248 on a real KITTI frame (issue 9).

    .venv/bin/python benchmarks/bench_fusion.py [--repeats 3] [--threads 2] [--weights NET --fusion-weights F]

The KITTI 2015 frame 000046 (1242x375) is padded by edge replication to 1248x384. SGM (with the layers
the fusion reads) and the network run once; then, interleaved ``--repeats`` times, the network's match
(``CFPNetMatcher.match``, the shipped weights in the default dtype) and the fusion stage alone
(``LearnedFusionMatcher.combine``: features + model + the weighted-median refinement). Prints the medians
and their ratio (target <= 0.20), the split of the fusion stage into features, model and refinement (and
the third candidate, SGM at half resolution, for a fusion file with a gate), and the ratio without the
refinement (``refine="none"``). The third candidate runs in a thread while the other features are
computed, so its time is part of the features' wall time, not added to it. ``--weights`` and
``--fusion-weights`` time a candidate network and the fusion model trained on it
(``scripts/candidate_network.sh``'s OUT/weights/default.safetensors and OUT/fusion.safetensors) instead of
the shipped pair.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from stereopipe.fusion.matcher import LearnedFusionMatcher, default_candidate_matchers
from stereopipe.images import read_image

FRAME = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "kitti2015" / "training"


def pair() -> tuple[np.ndarray, np.ndarray]:
    left = read_image(FRAME / "image_2" / "000046_10.png")
    right = read_image(FRAME / "image_3" / "000046_10.png")
    pad = ((0, 384 - left.shape[0]), (0, 1248 - left.shape[1]), (0, 0))
    return np.pad(left, pad, mode="edge"), np.pad(right, pad, mode="edge")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weights", type=Path, help="CFP-Net weights (default: the shipped ones)")
    ap.add_argument("--fusion-weights", type=Path, help="fusion model (default: the shipped one)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    left, right = pair()
    net, sgm = default_candidate_matchers(args.weights)
    fusion = LearnedFusionMatcher(net, sgm, weights=args.fusion_weights)
    b = sgm.match(left, right, None, 192)
    top = int(b.info["min_disparity"]) + int(b.info["num_disparities"])
    a = net.match(left, right, None, top)  # warm-up
    fusion.combine(left, right, a, b)
    t_net, t_fus, t_feat, t_model, t_refine, t_coarse = [], [], [], [], [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        a = net.match(left, right, None, top)
        t_net.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        r = fusion.combine(left, right, a, b)
        t_fus.append(time.perf_counter() - t0)
        t_feat.append(r.info["timings"]["features_s"])
        t_model.append(r.info["timings"]["model_s"])
        t_refine.append(r.info["timings"]["refine_s"])
        t_coarse.append(r.info["timings"].get("coarse_sgm_s", 0.0))  # files with a gate only
    med = statistics.median
    print(f"384x1248, {args.threads} threads, median of {args.repeats}, network dtype {a.info['dtype']}, "
          f"{a.info.get('network_bins', '?')} disparity bins searched")
    print("| | s |\n| --- | ---: |")
    print(f"| network (`CFPNetMatcher.match`) | {med(t_net):.3f} |")
    print(f"| fusion stage (`combine`) | {med(t_fus):.3f} ({med(t_fus) / med(t_net):.2f}x the network) |")
    if any(t_coarse):
        print(f"| SGM at half resolution (the third candidate; its own time, in a thread beside the features) "
              f"| {med(t_coarse):.3f} |")
    print(f"| of which features{' (with any wait for the third candidate)' if any(t_coarse) else ''} "
          f"| {med(t_feat):.3f} |")
    print(f"| of which the model | {med(t_model):.3f} |")
    print(f"| of which the refinement | {med(t_refine):.3f} |")
    bare = med([f - r for f, r in zip(t_fus, t_refine, strict=True)])  # per repeat, then the median
    print(f"| fusion stage without the refinement | {bare:.3f} ({bare / med(t_net):.2f}x the network) |")
    print(f"| SGM with its layers (once) | {b.info['timings'].get('sgbm', 0) + b.info['timings'].get('lr', 0):.3f} |")


if __name__ == "__main__":
    main()

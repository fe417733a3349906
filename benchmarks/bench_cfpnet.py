"""CFP-Net forward benchmark: the project's fast path against a naive execution of the same weights.

    .venv/bin/python benchmarks/bench_cfpnet.py            # 256x512 and 384x1248, D=192 (minutes)
    .venv/bin/python benchmarks/bench_cfpnet.py --quick    # 256x512 only, one repeat
    .venv/bin/python benchmarks/bench_cfpnet.py --profile  # + per-module / per-op time tables

Paths (all on the same weights, batch 1):
  naive      ``CFPNet.forward_reference`` under ``torch.no_grad``: loop-filled cost volume with in-place
             slice writes, every module unfused in eager fp32 (NCDHW), transposed convolutions as
             ``ConvTranspose3d``, trilinear resize, softmax over the full volume (the authors' forward).
  fast32     ``model.eval()(left, right)`` under ``torch.inference_mode`` (cfpnet.model.fast: BN folded,
             sub-pixel deconvs, composed final upsampling, channels-last, phase-layout soft-argmin,
             Winograd F(4,3) along D for the stride-1 3x3x3 convolutions).
  fastbf16   the same under ``torch.autocast("cpu", dtype=torch.bfloat16)`` (regression in fp32).

Each measurement runs in its own child process so that its peak memory is its own: "peak RSS" is the
child's ``ru_maxrss`` (whole process, includes the interpreter, torch and the weights, about 0.3-0.4 GB)
and "forward peak" subtracts the RSS measured just before the first forward. Time is wall clock of
one forward (the minimum over ``--repeats``; the first call is included when repeats is 1). Outputs
are compared against the naive output (max and mean absolute difference, pixels).

The weights are random (seed 0) with random BN statistics, and the final BN gain raised so that the
softmax is peaked (disparities spread over 0..D-1), so that the comparison is not trivially flat.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cfpnet  # noqa: E402


def _rss_bytes() -> int:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def make_model(max_disparity: int, seed: int = 0) -> cfpnet.CFPNet:
    """Random weights with random BN statistics and a sharp final softmax (see module docstring)."""
    torch.manual_seed(seed)
    model = cfpnet.cfpnet_paper(max_disparity=max_disparity)
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, torch.nn.modules.batchnorm._BatchNorm):
                mod.running_mean.uniform_(-0.2, 0.2)
                mod.running_var.uniform_(0.5, 2.0)
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.uniform_(-0.2, 0.2)
        model.aggregation.upsample.to_full[1].weight.fill_(40.0)
    return model.eval()


def child(args: argparse.Namespace) -> None:
    """Run one (path, size) measurement; write a JSON line and the disparity as .npy."""
    torch.set_num_threads(args.threads)
    model = make_model(args.maxdisp)
    model.load_state_dict(torch.load(args.weights, weights_only=True))
    h, w = args.height, args.width
    gen = torch.Generator().manual_seed(1)
    left = torch.randn(1, 3, h, w, generator=gen)
    right = torch.randn(1, 3, h, w, generator=gen)
    base = _rss_bytes()
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        if args.path == "naive":
            with torch.no_grad():
                disp = model.forward_reference(left, right)
        elif args.path == "fast32":
            with torch.inference_mode():
                disp = model(left, right)
        else:
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                disp = model(left, right)
        times.append(time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    np.save(args.out, disp.float().numpy())
    print(json.dumps({"path": args.path, "time_s": min(times), "times": times, "peak_rss": peak,
                      "forward_peak": peak - base}))


def per_module_table(model: cfpnet.CFPNet, left: torch.Tensor, right: torch.Tensor) -> list[tuple[str, float]]:
    """Naive path: wall time per top-level module (feature_extraction and each 3D module), via hooks."""
    times: dict[str, float] = defaultdict(float)
    starts: dict[str, float] = {}
    handles = []
    for name, mod in model.named_children():
        handles.append(mod.register_forward_pre_hook(lambda m, i, n=name: starts.__setitem__(n, time.perf_counter())))
        handles.append(mod.register_forward_hook(
            lambda m, i, o, n=name: times.__setitem__(n, times[n] + time.perf_counter() - starts[n])))
    t0 = time.perf_counter()
    model.forward_reference(left, right)
    total = time.perf_counter() - t0
    for hnd in handles:
        hnd.remove()
    rows = sorted(times.items(), key=lambda kv: -kv[1])
    rows.append(("(outside modules: cost volume, resize, softmax, regression)", total - sum(times.values())))
    rows.append(("TOTAL", total))
    return rows


def fast_op_table(model: cfpnet.CFPNet, left: torch.Tensor, right: torch.Tensor, dtype: torch.dtype | None,
                  limit: int = 15) -> str:
    from torch.profiler import ProfilerActivity, profile

    with torch.inference_mode(), profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        if dtype is None:
            model(left, right)
        else:
            with torch.autocast("cpu", dtype=dtype):
                model(left, right)
    return prof.key_averages(group_by_input_shape=True).table(
        sort_by="self_cpu_time_total", row_limit=limit, max_name_column_width=28, max_shapes_column_width=70)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="256x512 only, one repeat")
    ap.add_argument("--sizes", default="256x512,384x1248")
    ap.add_argument("--maxdisp", type=int, default=192)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--paths", default="naive,fast32,fastbf16")
    ap.add_argument("--profile", action="store_true", help="print per-module (naive) and per-op (fast) tables")
    # child-process arguments
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--path", help=argparse.SUPPRESS)
    ap.add_argument("--height", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--width", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--weights", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args)
        return
    if args.quick:
        args.sizes, args.repeats = "256x512", 1
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    paths = args.paths.split(",")
    print(f"torch {torch.__version__}, threads {args.threads}, max disparity {args.maxdisp}, "
          f"repeats {args.repeats}, cpu: {os.cpu_count()} logical")
    model = make_model(args.maxdisp)
    print(f"parameters: {cfpnet.count_parameters(model):,}")
    with tempfile.TemporaryDirectory() as tmp:
        weights = Path(tmp) / "w.pt"
        torch.save(model.state_dict(), weights)
        for h, w in sizes:
            results = {}
            for path in paths:
                out = Path(tmp) / f"{path}_{h}x{w}.npy"
                cmd = [sys.executable, __file__, "--child", "--path", path, "--height", str(h), "--width", str(w),
                       "--weights", str(weights), "--out", str(out), "--maxdisp", str(args.maxdisp),
                       "--repeats", str(args.repeats), "--threads", str(args.threads)]
                res = subprocess.run(cmd, capture_output=True, text=True)
                if res.returncode != 0:
                    print(f"{path} {h}x{w} failed:\n{res.stderr[-2000:]}")
                    continue
                results[path] = json.loads(res.stdout.strip().splitlines()[-1])
                results[path]["disp"] = np.load(out)
            print(f"\n== {h}x{w}, D={args.maxdisp} ==")
            print(f"{'path':10s} {'time s':>8s} {'speed-up':>9s} {'peak RSS GB':>12s} {'fwd peak GB':>12s} "
                  f"{'mem ratio':>10s} {'max|d-naive|':>13s} {'mean|d-naive|':>14s}")
            ref = results.get("naive")
            for path, r in results.items():
                speed = f"{ref['time_s'] / r['time_s']:.2f}x" if ref else "-"
                ratio = f"{r['forward_peak'] / ref['forward_peak']:.2f}" if ref else "-"
                diff = np.abs(r["disp"] - ref["disp"]) if ref else None
                mx = f"{diff.max():.2e}" if diff is not None else "-"
                mn = f"{diff.mean():.2e}" if diff is not None else "-"
                print(f"{path:10s} {r['time_s']:8.2f} {speed:>9s} {r['peak_rss'] / 1e9:12.2f} "
                      f"{r['forward_peak'] / 1e9:12.2f} {ratio:>10s} {mx:>13s} {mn:>14s}")
            if ref:
                d = ref["disp"]
                print(f"naive disparity range {d.min():.1f}..{d.max():.1f} px, std {d.std():.1f}")
            est = cfpnet.estimate_memory(model.config, h, w)
            print(f"estimate_memory (fast fp32): {est / 1e9:.2f} GB")
    if args.profile:
        h, w = sizes[0]
        gen = torch.Generator().manual_seed(1)
        left = torch.randn(1, 3, h, w, generator=gen)
        right = torch.randn(1, 3, h, w, generator=gen)
        print(f"\n== naive path, time per module at {h}x{w} ==")
        for name, t in per_module_table(model, left, right):
            print(f"{name:62s} {t:8.3f} s")
        print(f"\n== fast fp32 path, top ops at {h}x{w} ==")
        print(fast_op_table(model, left, right, None))


if __name__ == "__main__":
    main()

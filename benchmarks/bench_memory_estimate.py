"""``cfpnet.estimate_memory`` against the measured peak of one forward, for every shipped/builder
configuration, and the time of what ``stereopipe process --method cfpnet`` runs (``CFPNetMatcher``)
against the model's own forward.

    .venv/bin/python benchmarks/bench_memory_estimate.py                      # 384x1248, all configs
    .venv/bin/python benchmarks/bench_memory_estimate.py --size 192x624 --configs slim,paper
    .venv/bin/python benchmarks/bench_memory_estimate.py --skip-memory        # only the time ratio
    .venv/bin/python benchmarks/bench_memory_estimate.py --skip-memory --time-model paper --dtype auto

Memory: each configuration runs in a fresh child process (random weights, eval mode, inference
mode). After a small warm-up forward (library start-up is not what the estimate covers), the peak
RSS (``VmHWM``) is reset to the current RSS through ``/proc/self/clear_refs``; the measured peak is
``VmHWM - VmRSS`` after one forward at the given size, with transparent huge pages off for the
process. Time: the shipped weights (``cfpnet.load("default")``, or with ``--time-model paper`` the
paper's network with random weights, D = 192), one random-texture pair, the matcher and ``model(l, r)``
(with the weights' soft-argmin window, as the matcher runs it) alternated in one process, minimum over
``--repeats``; ``--dtype auto`` runs both as ``process``'s default does (bfloat16 autocast on CPUs with
native bf16, float32 elsewhere).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CONFIGS = {
    "paper": "cfpnet.CFPNetConfig()",
    "paper-trilinear": "cfpnet.CFPNetConfig(upsampling='trilinear')",
    "spp": "cfpnet.CFPNetConfig(pyramid='spp')",
    "aspp": "cfpnet.CFPNetConfig(pyramid='aspp')",
    "slim": "cfpnet.slim_config()",  # the shipped weights' configuration (trilinear, D = 96)
    "slim-deconv": "cfpnet.CFPNetConfig(**{**cfpnet.slim_config().to_dict(), 'upsampling': 'deconv'})",
}


def _status_kb(field: str) -> int:
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith(field + ":"))


def child_memory(config_expr: str, height: int, width: int) -> None:
    """One forward of ``config_expr`` at height x width; print measured and estimated bytes as JSON."""
    ctypes.CDLL(None).prctl(41, 1, 0, 0, 0)  # PR_SET_THP_DISABLE: RSS independent of the host's THP state
    import torch

    import cfpnet

    torch.manual_seed(0)
    config = eval(config_expr, {"cfpnet": cfpnet})
    model = cfpnet.build(config).eval()
    with torch.inference_mode():
        model(torch.randn(1, 3, 64, 64), torch.randn(1, 3, 64, 64))
    left, right = torch.randn(1, 3, height, width), torch.randn(1, 3, height, width)
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")  # reset VmHWM to VmRSS
    before = _status_kb("VmRSS")
    with torch.inference_mode():
        model(left, right)
    measured = (_status_kb("VmHWM") - before) * 1024
    print(json.dumps({"measured": measured, "estimate": cfpnet.estimate_memory(config, height, width)}))


def time_ratio(height: int, width: int, repeats: int, which: str = "shipped",
               dtype: str = "float32") -> dict[str, float]:
    """Seconds of ``CFPNetMatcher.match`` and of ``model(l, r)`` (same process, same precision) with the
    shipped weights or (``which="paper"``) the paper's network, random weights."""
    import numpy as np
    import torch

    import cfpnet
    from cfpnet.normalise import normalise
    from stereopipe.matchers.cfpnet import CFPNetMatcher

    if which == "paper":
        torch.manual_seed(0)
        model = cfpnet.build(cfpnet.CFPNetConfig()).eval()
    else:
        model = cfpnet.load("default")
    matcher = CFPNetMatcher(model=model, dtype=dtype)
    autocast = matcher.dtype != torch.float32
    rng = np.random.default_rng(0)
    wide = rng.integers(0, 256, size=(height, width + 8, 3), dtype=np.uint8)
    left, right = np.ascontiguousarray(wide[:, 8:]), np.ascontiguousarray(wide[:, :width])
    lt = normalise(torch.from_numpy(left).permute(2, 0, 1)[None].float() / 255)
    rt = normalise(torch.from_numpy(right).permute(2, 0, 1)[None].float() / 255)
    t_match, t_fwd, t_net = [], [], []

    def run_match() -> None:
        t0 = time.perf_counter()
        res = matcher.match(left, right)
        t_match.append(time.perf_counter() - t0)
        t_net.append(res.info["timings"]["network_s"])

    # the forward with the soft-argmin the matcher asks of it (the shipped weights' window)
    kw = {} if matcher.regression_radius is None else {"regression_radius": matcher.regression_radius}

    def run_forward() -> None:
        t0 = time.perf_counter()
        with torch.inference_mode(), torch.autocast("cpu", dtype=matcher.dtype, enabled=autocast):
            model(lt, rt, **kw)
        t_fwd.append(time.perf_counter() - t0)

    with torch.inference_mode():  # warm-up (library start-up, first-call allocations)
        model(lt[..., :64, :64], rt[..., :64, :64])
    for i in range(repeats):  # alternate the order so that neither always runs first
        for fn in ((run_match, run_forward) if i % 2 == 0 else (run_forward, run_match)):
            fn()
    return {"match_s": min(t_match), "match_network_s": min(t_net), "forward_s": min(t_fwd)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="384x1248", help="HxW")
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--skip-time", action="store_true")
    ap.add_argument("--time-model", choices=("shipped", "paper"), default="shipped",
                    help="the network the time ratio runs (paper: random weights, D = 192)")
    ap.add_argument("--dtype", choices=("float32", "auto"), default="float32",
                    help="precision of the timed matcher and forward (auto: as process's default)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    h, w = (int(v) for v in args.size.split("x"))
    if args.threads:
        os.environ["OMP_NUM_THREADS"] = str(args.threads)
    if args.child:
        child_memory(CONFIGS[args.child], h, w)
        return
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"{time.strftime('%Y-%m-%d')}, {platform.node()}, {os.cpu_count()} logical CPUs, torch "
          f"{torch.__version__}, threads {torch.get_num_threads()}, size {h}x{w}")
    if not args.skip_memory:
        print(f"{'config':16s} {'estimate MiB':>13s} {'measured MiB':>13s} {'error':>8s}")
        for name in args.configs.split(","):
            cmd = [sys.executable, __file__, "--child", name, "--size", args.size]
            if args.threads:
                cmd += ["--threads", str(args.threads)]
            res = subprocess.run(cmd, capture_output=True, text=True, env=os.environ)
            if res.returncode != 0:
                print(f"{name}: failed\n{res.stderr[-2000:]}")
                continue
            r = json.loads(res.stdout.strip().splitlines()[-1])
            err = r["estimate"] / r["measured"] - 1
            print(f"{name:16s} {r['estimate'] / 2**20:13.0f} {r['measured'] / 2**20:13.0f} {err:+8.1%}",
                  flush=True)
    if not args.skip_time:
        t = time_ratio(h, w, args.repeats, args.time_model, args.dtype)
        print(f"{args.time_model} network, dtype {args.dtype}: matcher.match {t['match_s']:.2f} s "
              f"(network {t['match_network_s']:.2f} s), "
              f"model(l, r) {t['forward_s']:.2f} s, ratio match/forward {t['match_s'] / t['forward_s']:.2f}, "
              f"network/forward {t['match_network_s'] / t['forward_s']:.2f}")


if __name__ == "__main__":
    main()

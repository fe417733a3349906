"""The inference memory estimate against the measured peak of one forward (fresh process, VmHWM reset),
for every shipped/builder configuration."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch

from cfpnet import CFPNetConfig, estimate_memory, slim_config
from cfpnet.errors import CFPNetError

_CHILD = r"""
import ctypes, json
ctypes.CDLL(None).prctl(41, 1, 0, 0, 0)  # PR_SET_THP_DISABLE: huge pages would make RSS depend on the host's state
import torch, cfpnet


def status_kb(field):
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith(field + ":"))


torch.set_num_threads(1)
torch.manual_seed(0)
cfg = cfpnet.CFPNetConfig.from_dict({cfg!r})
model = cfpnet.build(cfg).eval()
with torch.inference_mode():  # library start-up (oneDNN, thread pools) is not what the estimate covers
    model(torch.randn(1, 3, 64, 64), torch.randn(1, 3, 64, 64))
left, right = torch.randn(1, 3, {h}, {wd}), torch.randn(1, 3, {h}, {wd})
with open("/proc/self/clear_refs", "w") as fh:  # reset the peak RSS (VmHWM) to the current RSS
    fh.write("5")
before = status_kb("VmRSS")
with torch.inference_mode():
    model(left, right)
print(json.dumps({{"extra": (status_kb("VmHWM") - before) * 1024}}))
"""

#: every configuration a builder makes or the shipped weights use
SHIPPED = {
    "paper": CFPNetConfig(),
    "paper-trilinear": CFPNetConfig(upsampling="trilinear"),
    "spp": CFPNetConfig(pyramid="spp"),
    "aspp": CFPNetConfig(pyramid="aspp"),
    "slim": slim_config(),  # cfpnet/weights/default.safetensors
    "slim-deconv": CFPNetConfig(**{**slim_config().to_dict(), "upsampling": "deconv"}),
}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
@pytest.mark.parametrize("name", list(SHIPPED))
def test_estimate_close_to_measured_peak(name: str) -> None:
    # 192x624 keeps each child to seconds; the allocator's own slack weighs more at this size than at
    # 384x1248 (where benchmarks/bench_memory_estimate.py shows every configuration within 15 %), hence 20 %.
    # The slim networks need only ~160 MB there, where that slack alone varied their measured peak by
    # 176-208 MB between runs (ratio 0.79-0.89): they are measured at 384x1248 (~500 MB, a few seconds).
    cfg = SHIPPED[name]
    h, wd = (384, 1248) if name.startswith("slim") else (192, 624)
    code = _CHILD.format(cfg=cfg.to_dict(), h=h, wd=wd)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    measured = json.loads(res.stdout.strip().splitlines()[-1])["extra"]
    est = estimate_memory(cfg, h, wd)
    print(f"{name}: measured {measured / 2**20:.0f} MiB, estimate {est / 2**20:.0f} MiB, ratio {est / measured:.2f}")
    assert abs(est / measured - 1) <= 0.20, (measured, est)


def test_estimate_scales_with_size_disparity_and_dtype() -> None:
    cfg = CFPNetConfig()
    small = estimate_memory(cfg, 256, 512)
    assert estimate_memory(cfg, 384, 1248) > 3 * small
    assert estimate_memory(CFPNetConfig(max_disparity=96), 384, 1248) < estimate_memory(cfg, 384, 1248)
    assert estimate_memory(cfg, 384, 1248, dtype=torch.bfloat16) < estimate_memory(cfg, 384, 1248)
    assert estimate_memory(cfg, 384, 1248, batch=2) > 1.9 * estimate_memory(cfg, 384, 1248) - 1e8
    assert estimate_memory(cfg, 384, 1248, path="reference") > estimate_memory(cfg, 384, 1248)
    assert estimate_memory(cfg.to_dict(), 250, 500) == estimate_memory(cfg, 256, 512)  # padded to 32
    with pytest.raises(CFPNetError):
        estimate_memory(cfg, 0, 10)

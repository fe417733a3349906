"""The JSON report of a processed frame: method and why, timings, validity, depth, calibration."""

from __future__ import annotations

import json
import platform
from typing import Any

import numpy as np

from stereopipe.depth import depth_statistics
from stereopipe.frame import StereoFrame


def versions() -> dict[str, str]:
    """Versions of stereopipe and the libraries that shape its results."""
    out = {"python": platform.python_version()}
    for name in ("stereopipe", "torch", "kornia", "cv2", "open3d", "numpy"):
        try:
            if name == "stereopipe":
                from importlib.metadata import version

                out[name] = version("stereopipe")
            else:
                out[name] = str(__import__(name).__version__)
        except Exception:  # a missing optional library is reported as absent, not fatal
            out[name] = "absent"
    return out


def calibration_summary(frame: StereoFrame) -> dict[str, Any]:
    """Calibration and rectified geometry in metres and pixels."""
    out: dict[str, Any] = {}
    c = frame.calibration
    if c is not None:
        out.update(
            {
                "source": c.source,
                "source_units": c.source_units,
                "image_size": list(c.image_size),
                "baseline_m": c.baseline,
                "fx_left": float(c.K1[0, 0]),
                "fy_left": float(c.K1[1, 1]),
                "already_rectified": c.is_rectified,
            }
        )
    g = frame.geometry
    if g is not None:
        out["rectified"] = {
            "focal_px": g.focal,
            "baseline_m": g.baseline,
            "cx": g.cx,
            "cy": g.cy,
            "doffs_px": g.doffs,
            "vertical": g.vertical,
            "passthrough": g.passthrough,
            "image_size": list(g.image_size),
        }
    return out


def frame_report(frame: StereoFrame) -> dict[str, Any]:
    """Everything worth knowing about how a frame was processed, as JSON-ready data."""
    report: dict[str, Any] = {"name": frame.name}
    disp_info = dict(frame.info.get("disparity", {}))
    report["method"] = disp_info.pop("method", None)
    report["method_reason"] = disp_info.pop("reason", None)
    report["disparity"] = disp_info
    report["timings_s"] = {k: round(v, 4) for k, v in frame.timings.items()}
    report["timings_s"]["total"] = round(sum(frame.timings.values()), 4)
    if frame.disparity is not None:
        valid = np.isfinite(frame.disparity)
        report["valid_fraction"] = float(valid.mean())
        report["disparity_stats_px"] = depth_statistics(frame.disparity)
    if frame.depth is not None:  # the depth stage's own statistics when it recorded them
        report["depth_stats_m"] = frame.info.get("depth") or depth_statistics(frame.depth)
    if frame.cloud is not None:
        report["cloud_points"] = len(frame.cloud.points)
    if frame.mesh is not None:
        report["mesh"] = {"vertices": len(frame.mesh.vertices), "triangles": len(frame.mesh.triangles)}
    for key, value in frame.info.items():
        if key not in ("disparity", "depth"):
            report.setdefault(key, value)
    report["calibration"] = calibration_summary(frame)
    report["warnings"] = list(frame.warnings)
    report["versions"] = versions()
    return report


def _clean(obj: Any) -> Any:
    """Recursively convert numpy values to Python ones and non-finite floats to None (valid JSON)."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return str(obj)


def to_json(data: Any) -> str:
    """Strict JSON text (numpy converted, NaN/inf written as null)."""
    return json.dumps(_clean(data), indent=2, allow_nan=False) + "\n"

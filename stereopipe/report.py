"""The JSON report of a processed frame: method and why, timings, validity, depth, calibration."""

from __future__ import annotations

import platform
from typing import Any

import numpy as np

from stereopipe.depth import depth_statistics
from stereopipe.errors import InputError
from stereopipe.frame import StereoFrame


def _installed_versions() -> dict[str, str]:
    """Installed distributions' versions, from the ``NAME-VERSION.dist-info`` folder names on ``sys.path``.

    Keys are lower case with ``-`` and ``.`` as ``_`` (how those folder names spell a distribution).
    Listing the folders takes about a millisecond, where ``importlib.metadata.version`` imports the
    email parser and reads each distribution's METADATA file (~50 ms for the names below).
    """
    import os
    import sys

    found: dict[str, str] = {}
    for entry in sys.path:
        try:
            names = os.listdir(entry or ".")
        except OSError:
            continue
        for folder in names:
            name, sep, version = folder.removesuffix(".dist-info").rpartition("-")
            if folder.endswith(".dist-info") and sep and name:
                found.setdefault(name.lower().replace("-", "_").replace(".", "_"), version)
    return found


def versions() -> dict[str, str]:
    """Versions of stereopipe and the libraries that shape its results.

    A library the run has not imported is looked up among the installed distributions, not imported
    (a lean SGM run loads neither torch, Kornia nor Open3D just to report their versions).
    """
    import sys

    out = {"python": platform.python_version()}
    installed: dict[str, str] | None = None
    for name in ("stereopipe", "torch", "kornia", "cv2", "open3d", "numpy"):
        module = sys.modules.get(name)
        if name == "cv2" and module is None:
            try:
                import cv2 as module
            except ImportError:
                module = None
        version = getattr(module, "__version__", None) if name != "stereopipe" else None
        if version is None:
            if installed is None:
                installed = _installed_versions()
            version = installed.get(name) or _metadata_version(name)
        out[name] = str(version)
    return out


def _metadata_version(name: str) -> str:
    """``importlib.metadata``'s version of ``name`` (for installs without a dist-info folder), or "absent"."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "absent"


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
            "first_camera": g.first_camera,
            "mirrored": g.mirrored,
            "passthrough": g.passthrough,
            "image_size": list(g.image_size),
        }
    return out


def ground_truth_metrics(frame: StereoFrame, gt: np.ndarray) -> dict[str, Any]:
    """Metrics of the frame's disparity against ground truth (``cfpnet.metrics.compute_metrics``);
    in compare mode, one entry per compared matcher.

    Raises:
        InputError: no disparity, or a ground truth of another size than the disparity.
    """
    from cfpnet.metrics import compute_metrics

    if frame.disparity is None:
        raise InputError("ground-truth metrics need a disparity: run a disparity stage first")
    if gt.shape != frame.disparity.shape:
        raise InputError(f"ground truth is {gt.shape[1]}x{gt.shape[0]} but the disparity is "
                         f"{frame.disparity.shape[1]}x{frame.disparity.shape[0]}")
    if frame.comparison is not None and frame.comparison.results:
        return {name: compute_metrics(r.disparity, gt) for name, r in frame.comparison.results.items()}
    return compute_metrics(frame.disparity, gt)


def frame_report(frame: StereoFrame, gt: np.ndarray | None = None) -> dict[str, Any]:
    """Everything worth knowing about how a frame was processed, as JSON-ready data.

    ``valid_fraction`` = ``measured_fraction`` counts the pixels the matcher measured;
    ``filled_fraction`` those it only filled in (holes), which are finite in the disparity map too.
    ``calibration.rectified.first_camera`` says where the first camera sits ("left", "right", "top",
    "bottom"; ``mirrored`` for right and bottom, matched mirrored); ``warnings`` lists every warning.

    With ``gt`` (H x W ground-truth disparity) ``report["disparity"]["metrics"]`` holds
    :func:`ground_truth_metrics`.
    """
    report: dict[str, Any] = {"name": frame.name}
    disp_info = dict(frame.info.get("disparity", {}))
    if gt is not None:
        disp_info["metrics"] = ground_truth_metrics(frame, gt)
    report["method"] = disp_info.pop("method", None)
    report["method_reason"] = disp_info.pop("reason", None)
    report["disparity"] = disp_info
    report["timings_s"] = {k: round(v, 4) for k, v in frame.timings.items()}
    report["timings_s"]["total"] = round(sum(frame.timings.values()), 4)
    if frame.disparity is not None:
        finite = float(np.isfinite(frame.disparity).mean())
        measured = float(min(disp_info.get("measured_fraction", finite), finite))
        report["valid_fraction"] = measured  # measured pixels only: filled holes are not "valid"
        report["measured_fraction"] = measured
        report["filled_fraction"] = max(finite - measured, 0.0)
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

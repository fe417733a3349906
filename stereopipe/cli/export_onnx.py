"""``stereopipe export-onnx``: the CFP-Net network as an ONNX model for onnxruntime, TensorRT, OpenVINO, ...

The exported graph is the network's own forward (the plain modules, which is what tracing records;
the same function as the fast inference path), with two inputs and two outputs:

- ``left``, ``right``: N x 3 x H x W RGB scaled to [0, 1] and normalised per channel with the mean and
  std stored in the model's metadata (ImageNet's for the shipped weights), float32 (or float16 with
  ``--dtype float16``). H x W is fixed at export time (``--height``/``--width``): the network's
  pooling kernels and resize targets depend on the input size, so the traced graph holds them as
  constants. ``--dynamic`` makes the batch axis N dynamic. Any H x W works: the graph pads to
  multiples of 32 and crops back.
- ``disparity``: N x H x W float32, pixels, left image as reference: the soft-argmin the weights'
  metadata asks for (over +-``regression_radius`` bins around the most likely disparity for the shipped
  weights, as ``stereopipe process`` runs them; over all bins for weights that name none).
- ``confidence``: N x H x W float32 in [0, 1], the softmax peak mass within +-2 px of the most likely
  disparity (what ``stereopipe process`` uses).

The model's ``metadata_props`` say all of that in machine-readable form (keys in :data:`METADATA_KEYS`),
so a deployment reads its preprocessing from the file. The file is written atomically (a temporary
file in the target's folder, renamed into place after the export and its check), and, when
onnxruntime is installed, the export is run on a test pair and compared with PyTorch's output.

Needs the ``onnx`` extra (``pip install -e ".[onnx]"``: onnx and onnxruntime). torch and onnx are
imported inside the functions, so ``stereopipe --help`` loads neither.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from stereopipe.hashing import file_sha256

if TYPE_CHECKING:
    import torch

INPUT_NAMES = ("left", "right")
OUTPUT_NAMES = ("disparity", "confidence")
#: confidence window (px) baked into the exported graph, the one ``stereopipe process`` uses
CONFIDENCE_RADIUS = 2
DTYPES = ("float32", "float16")
#: the ``metadata_props`` every exported model carries
METADATA_KEYS = (
    "producer", "stereopipe_version", "weights", "weights_sha256", "cfpnet_config", "max_disparity",
    "normalisation", "mean", "std", "input_names", "input_layout", "input_dtype", "input_height",
    "input_width", "dynamic_batch", "output_names", "output_layout", "confidence", "regression", "opset",
)  # fmt: skip
#: max |ONNX - PyTorch| disparity (px) accepted by the check, per export dtype
DEFAULT_TOLERANCE_PX = {"float32": 1e-2, "float16": 0.5}


@dataclass(frozen=True)
class VerifyResult:
    """What the onnxruntime check measured: max absolute differences to PyTorch on the test pair(s)."""

    onnxruntime_version: str
    shapes: tuple[tuple[int, ...], ...]
    max_disparity_diff: float
    max_confidence_diff: float


def regression_radius_of(model: torch.nn.Module) -> int | None:
    """The soft-argmin window the weights' metadata asks for (bins), None for all bins."""
    from stereopipe.matchers.cfpnet import REGRESSION_RADIUS_KEY, parse_regression_radius

    return parse_regression_radius((getattr(model, "metadata", None) or {}).get(REGRESSION_RADIUS_KEY))


def run_network(model: torch.nn.Module, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(disparity, confidence)`` of the network as exported: the matcher's confidence window and the
    weights' soft-argmin window."""
    kw = {} if (r := regression_radius_of(model)) is None else {"regression_radius": r}
    return model(left, right, return_confidence=True, confidence_radius=CONFIDENCE_RADIUS, **kw)


def export_wrapper(model: torch.nn.Module) -> torch.nn.Module:
    """``model`` as a module whose forward returns ``(disparity, confidence)`` (what gets traced)."""
    import torch

    class DisparityAndConfidence(torch.nn.Module):
        def __init__(self, net: torch.nn.Module) -> None:
            super().__init__()
            self.net = net

        def forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            return run_network(self.net, left, right)

    # eval() on the wrapper too: the exporter restores every submodule to the *wrapper's* mode
    # afterwards, and a wrapper left in training mode would switch the network to training mode.
    return DisparityAndConfidence(model).eval()


def _missing_extra(module: str) -> Exception:
    from stereopipe.errors import StereopipeError

    return StereopipeError(
        f"stereopipe export-onnx needs the Python package {module!r}: install the onnx extra "
        f"(pip install -e \".[onnx]\", or pip install onnx onnxruntime)")


def sample_pair(batch: int, height: int, width: int, shift: int = 6, seed: int = 0) -> tuple[Any, Any]:
    """A deterministic normalised stereo pair (N x 3 x H x W float32): smooth random texture, the right
    view the left one shifted by ``shift`` px (so that the network's output is a real disparity map)."""
    import torch
    import torch.nn.functional as F

    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(batch, 3, max(2, height // 4), max(2, (width + shift) // 4), generator=g)
    image = F.interpolate(coarse, size=(height, width + shift), mode="bilinear", align_corners=False)
    image = (image - 0.45) / 0.225
    return image[..., :width].contiguous(), image[..., shift:].contiguous()  # x_right = x_left - shift


def build_metadata(
    model: torch.nn.Module, weights: str, weights_file: Path | None, height: int, width: int, dynamic: bool,
    dtype: str, opset: int,
) -> dict[str, str]:
    """The ``metadata_props`` of the exported model (all values strings, as ONNX stores them)."""
    from importlib.metadata import PackageNotFoundError, version

    from cfpnet.normalise import IMAGENET_NORMALISATION

    try:
        sp_version = version("stereopipe")
    except PackageNotFoundError:  # a source tree that is not installed
        sp_version = "unknown"
    config = model.config
    norm = dict(getattr(model, "metadata", {}).get("normalisation") or IMAGENET_NORMALISATION)
    batch = "N (dynamic)" if dynamic else "1"
    meta = {
        "producer": "stereopipe export-onnx",
        "stereopipe_version": sp_version,
        "weights": weights,
        "weights_sha256": file_sha256(weights_file) if weights_file is not None else "",
        "cfpnet_config": json.dumps(config.to_dict(), sort_keys=True),
        "max_disparity": str(int(config.max_disparity)),
        "normalisation": json.dumps(norm, sort_keys=True),
        "mean": json.dumps(list(norm["mean"])),
        "std": json.dumps(list(norm["std"])),
        "input_names": ",".join(INPUT_NAMES),
        "input_layout": f"NCHW: {batch} x 3 x {height} x {width}, RGB, (x / 255 - mean) / std per channel; "
                        "rectified pair, left image first",
        "input_dtype": dtype,
        "input_height": str(height),
        "input_width": str(width),
        "dynamic_batch": "true" if dynamic else "false",
        "output_names": ",".join(OUTPUT_NAMES),
        "output_layout": f"disparity: {batch} x {height} x {width} float32 pixels (left reference, "
                         f"0 .. max_disparity); confidence: {batch} x {height} x {width} float32 in [0, 1]",
        "confidence": f"softmax peak mass within +-{CONFIDENCE_RADIUS} px of the most likely disparity",
        "regression": ("soft-argmin over all disparities" if (r := regression_radius_of(model)) is None
                       else f"soft-argmin over +-{r} px around the most likely disparity"),
        "opset": str(opset),
    }
    return meta


def export_model(
    model: torch.nn.Module, path: Path, height: int, width: int, *, dynamic: bool = False, opset: int = 17,
    dtype: str = "float32", metadata: dict[str, str] | None = None,
) -> None:
    """Trace ``model`` (a :class:`cfpnet.CFPNet` in eval mode) at N x 3 x ``height`` x ``width`` into the
    ONNX file ``path`` (written in place: callers wanting atomicity pass a temporary path), then store
    ``metadata`` in its ``metadata_props`` and check it with ``onnx.checker``."""
    import warnings

    import torch

    try:
        import onnx
    except ImportError:
        raise _missing_extra("onnx") from None
    torch_dtype = {"float32": torch.float32, "float16": torch.float16}[dtype]
    left, right = sample_pair(1, height, width)
    args = (left.to(torch_dtype), right.to(torch_dtype))
    axes: dict[str, dict[int, str]] | None = None
    if dynamic:
        axes = {name: {0: "batch"} for name in INPUT_NAMES + OUTPUT_NAMES}
    with warnings.catch_warnings(), torch.no_grad():
        # the tracer's notes on shape-dependent Python values (the sizes it bakes in, as documented
        # above) and the legacy exporter's deprecation notice are not the user's business
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.filterwarnings("ignore", message=".*legacy TorchScript-based ONNX export.*")
        warnings.filterwarnings("ignore", message="Constant folding - Only steps=1")
        torch.onnx.export(
            export_wrapper(model), args, str(path), dynamo=False, opset_version=opset,
            input_names=list(INPUT_NAMES), output_names=list(OUTPUT_NAMES), dynamic_axes=axes,
            do_constant_folding=True,
        )
    proto = onnx.load(str(path))
    del proto.metadata_props[:]
    for key, value in (metadata or {}).items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    proto.doc_string = "CFP-Net stereo disparity, exported by stereopipe export-onnx"
    onnx.checker.check_model(proto)
    onnx.save(proto, str(path))


def verify(model: torch.nn.Module, path: Path, height: int, width: int, *, dynamic: bool = False,
           dtype: str = "float32") -> VerifyResult | None:
    """Run the ONNX file in onnxruntime (CPU) on :func:`sample_pair` and compare with ``model``'s output in
    the same dtype (batch 1, and batch 2 too when the batch axis is dynamic). None when onnxruntime
    is not installed."""
    try:
        import onnxruntime as ort
    except ImportError:
        return None
    import numpy as np
    import torch

    torch_dtype = {"float32": torch.float32, "float16": torch.float16}[dtype]
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    d_max = c_max = 0.0
    shapes = []
    for batch in (1, 2) if dynamic else (1,):
        left, right = (t.to(torch_dtype) for t in sample_pair(batch, height, width, seed=batch))
        with torch.no_grad():
            ref_d, ref_c = run_network(model, left, right)
        disp, conf = session.run(list(OUTPUT_NAMES), {"left": left.numpy(), "right": right.numpy()})
        if disp.shape != tuple(ref_d.shape):
            from stereopipe.errors import StereopipeError

            raise StereopipeError(f"{path}: onnxruntime returned disparity of shape {disp.shape}, "
                                  f"expected {tuple(ref_d.shape)}")
        for name, out in (("disparity", disp), ("confidence", conf)):
            if not np.isfinite(out).all():  # max() would pass a NaN difference as 0 (max(0.0, nan) == 0.0)
                from stereopipe.errors import StereopipeError

                raise StereopipeError(f"{path}: the exported network's {name} has "
                                      f"{int((~np.isfinite(out)).sum())} non-finite values of {out.size} (the "
                                      "weights hold NaN or infinite values?)")
        d_max = max(d_max, float(np.max(np.abs(disp.astype(np.float64) - ref_d.double().numpy()))))
        c_max = max(c_max, float(np.max(np.abs(conf.astype(np.float64) - ref_c.double().numpy()))))
        shapes.append(tuple(left.shape))
    return VerifyResult(ort.__version__, tuple(shapes), d_max, c_max)


def load_network(weights: str | None) -> tuple[torch.nn.Module, str, Path | None]:
    """``(model, weights label, weights file)`` for ``--weights`` (None: the shipped default weights)."""
    from cfpnet.hub import DEFAULT_WEIGHTS, load, resolve_weights

    path = resolve_weights(weights)
    model = load(path)
    label = weights if weights is not None else DEFAULT_WEIGHTS
    return model.eval(), str(label), path


@click.command("export-onnx")
@click.option("--weights", default=None, metavar="NAME_OR_FILE",
              help="Shipped weights name or checkpoint file (default: the shipped 'default' weights).")
@click.option("--height", type=click.IntRange(min=32, max=8192), default=384, show_default=True,
              help="Input height in pixels (fixed in the exported graph).")
@click.option("--width", type=click.IntRange(min=32, max=8192), default=640, show_default=True,
              help="Input width in pixels (fixed in the exported graph).")
@click.option("--dynamic", is_flag=True, help="Make the batch axis dynamic (height and width stay fixed).")
@click.option("--opset", type=click.IntRange(min=13, max=20), default=17, show_default=True,
              help="ONNX opset version.")
@click.option("--dtype", type=click.Choice(DTYPES), default="float32", show_default=True,
              help="Precision of the weights and inputs in the exported graph (outputs are float32).")
@click.option("--tolerance", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="Largest accepted |ONNX - PyTorch| disparity in px in the onnxruntime check "
                   "(default 0.01 for float32, 0.5 for float16).")
@click.option("-o", "--output", "output", required=True, type=click.Path(path_type=Path),
              help="The .onnx file to write.")
def export_onnx(weights: str | None, height: int, width: int, dynamic: bool, opset: int, dtype: str,
                tolerance: float | None, output: Path) -> None:
    """Export the CFP-Net network with its weights to an ONNX file.

    Inputs 'left' and 'right' (N x 3 x H x W, normalised RGB), outputs 'disparity' and 'confidence'
    (N x H x W); max disparity, normalisation mean/std and input layout are stored in the model's
    metadata. The export is checked with onnxruntime when it is installed. Needs the onnx extra.
    """
    from stereopipe.errors import OutputError, StereopipeError

    if output.is_dir():
        raise OutputError(f"{output}: is a folder; give the .onnx file to write")
    if output.parent.exists() and not output.parent.is_dir():
        raise OutputError(f"{output.parent}: is not a folder")
    try:
        import onnx  # noqa: F401  (checked before the slow parts)
    except ImportError:
        raise _missing_extra("onnx") from None
    from stereopipe.export.atomic import atomic_path

    model, label, weights_file = load_network(weights)
    if dtype == "float16":
        model = model.half()
    meta = build_metadata(model, label, weights_file, height, width, dynamic, dtype, opset)
    limit = tolerance if tolerance is not None else DEFAULT_TOLERANCE_PX[dtype]
    with atomic_path(output, suffix=".onnx") as tmp:
        try:
            export_model(model, tmp, height, width, dynamic=dynamic, opset=opset, dtype=dtype, metadata=meta)
        except RuntimeError as exc:  # torch.onnx.OnnxExporterError included
            raise StereopipeError(f"ONNX export failed at opset {opset}: {' '.join(str(exc).split())}") from exc
        result = verify(model, tmp, height, width, dynamic=dynamic, dtype=dtype)
        if result is not None and not result.max_disparity_diff <= limit:
            raise StereopipeError(
                f"the exported model differs from PyTorch by up to {result.max_disparity_diff:.3g} px of "
                f"disparity (limit {limit:g} px); nothing written")
    size_mb = output.stat().st_size / 1e6
    shape = f"{'N' if dynamic else '1'} x 3 x {height} x {width}"
    click.echo(f"wrote {output} ({size_mb:.1f} MB, opset {opset}, {dtype}, inputs {shape}, "
               f"max disparity {meta['max_disparity']} px, weights {label})")
    if result is None:
        click.echo("onnxruntime is not installed: the export was not run (pip install onnxruntime to check it)")
    else:
        shapes = ", ".join(" x ".join(str(v) for v in s) for s in result.shapes)
        click.echo(f"onnxruntime {result.onnxruntime_version} check on {shapes}: max |disparity difference| "
                   f"{result.max_disparity_diff:.3g} px, max |confidence difference| "
                   f"{result.max_confidence_diff:.3g} (against PyTorch {dtype})")

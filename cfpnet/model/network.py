"""CFP-Net: the full stereo network (feature extraction, cost volume, 3D aggregation, soft-argmin).

    CFPNet
      feature_extraction   FeatureExtraction: backbone (LFE), pyramid (levels[i].dilated/.pooled, fuse), head
      aggregation          CostAggregation: encoder, path_a, path_b, fusion, upsample

State-dict keys follow that tree (no ``module.`` prefix), e.g.
``feature_extraction.backbone.stage2.blocks.7.conv2.1.running_var``,
``feature_extraction.pyramid.levels.0.dilated.0.0.weight``, ``aggregation.path_b.up16.0.weight``,
``aggregation.upsample.to_full.1.weight``. The authors' layout and the project's own earlier flat layout
are translated when loading (:mod:`cfpnet.model.names`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cfpnet.config import CFPNetConfig
from cfpnet.errors import CFPNetError
from cfpnet.model.aggregation import CostAggregation
from cfpnet.model.cost_volume import concat_volume, concat_volume_loop
from cfpnet.model.features import FeatureExtraction
from cfpnet.model.regression import check_regression_radius, disparity_regression

SIZE_MULTIPLE = 32


def pad_to_multiple(x: torch.Tensor, multiple: int = SIZE_MULTIPLE) -> tuple[torch.Tensor, int]:
    """Zero-pad B x C x H x W on the **top** and **right** to multiples of ``multiple`` (the authors'
    KITTI convention). Returns the padded tensor and the number of rows added on top."""
    h, w = int(x.shape[-2]), int(x.shape[-1])
    top = (-h) % multiple
    right = (-w) % multiple
    if top == 0 and right == 0:
        return x, 0
    return F.pad(x, (0, right, top, 0)), top


class CFPNet(nn.Module):
    """CFP-Net. ``model(left, right)`` -> B x H x W disparity (pixels, float32, left reference).

    Inputs are B x 3 x H x W ImageNet-normalised RGB of any size: they are zero-padded top/right to
    multiples of 32 and the output cropped back. ``model(left, right, return_confidence=True,
    confidence_radius=r)`` returns ``(disparity, confidence)`` where confidence is the probability within
    +-r px of the most likely disparity (B x H x W in [0, 1]; r = 0, the default: the softmax peak
    ``max_d p(d)``). In ``eval()`` mode under ``torch.no_grad()``/``torch.inference_mode()`` with
    ``fast=True`` (default) the inference path of :mod:`cfpnet.model.fast` runs (same weights, same
    function: BN folded into convs, sub-pixel deconvolutions, the final upsampling as one sub-pixel
    convolution). In training mode with ``fast_training=True`` (default) the training path of
    :mod:`cfpnet.model.fast_train` runs (exact rewrites that hold under autograd: separable resize and
    soft-argmin with a written-out backward, BatchNorm on the channels-last M x C view). Otherwise (eval
    with autograd on, ``fast=False`` / ``fast_training=False``, tracing for ONNX export or
    ``torch.jit.trace``) the plain modules run (the exportable form of the same function).
    """

    def __init__(self, config: CFPNetConfig | None = None) -> None:
        super().__init__()
        self.config = config if config is not None else CFPNetConfig()
        self.fast = True
        self.fast_training = True
        self.feature_extraction = FeatureExtraction(self.config)
        self.aggregation = CostAggregation(self.config, 2 * self.feature_extraction.out_channels)

    # -- input checks -------------------------------------------------------------------------
    @staticmethod
    def _check_inputs(left: torch.Tensor, right: torch.Tensor) -> None:
        for name, t in (("left", left), ("right", right)):
            if not isinstance(t, torch.Tensor) or t.dim() != 4 or t.shape[1] != 3:
                shape = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
                raise CFPNetError(f"CFPNet input {name}: expected a B x 3 x H x W tensor, got {shape}")
            if not t.is_floating_point():
                raise CFPNetError(f"CFPNet input {name}: expected a floating tensor, got {t.dtype}")
        if left.shape != right.shape:
            raise CFPNetError(
                f"CFPNet inputs: left {tuple(left.shape)} and right {tuple(right.shape)} differ in shape")

    def _use_fast(self) -> bool:
        """The fast path runs in eval mode with ``fast=True`` and autograd off (``torch.no_grad`` /
        ``torch.inference_mode``: it writes in place), except while tracing/exporting (ONNX,
        ``torch.jit.trace``), which records the plain modules (the same function)."""
        if self.training or not self.fast or torch.is_grad_enabled():
            return False
        return not (torch.jit.is_tracing() or torch.onnx.is_in_onnx_export())

    def _use_fast_training(self, return_confidence: bool) -> bool:
        """The fast training path (:mod:`cfpnet.model.fast_train`) runs in training mode with
        ``fast_training=True`` (default) for the disparity alone, except while tracing/exporting."""
        if not self.training or not self.fast_training or return_confidence:
            return False
        return not (torch.jit.is_tracing() or torch.onnx.is_in_onnx_export())

    # -- forward ------------------------------------------------------------------------------
    def features(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both views through the shared extractor in one batch -> two B x C x H/4 x W/4 maps."""
        feats = self.feature_extraction(torch.cat([left, right], dim=0))
        return feats[: left.shape[0]], feats[left.shape[0]:]

    def forward(self, left: torch.Tensor, right: torch.Tensor, return_confidence: bool = False,
                confidence_radius: int = 0, regression_radius: int | None = None,
                target: torch.Tensor | None = None, target_scale: float = 1.0):
        """B x 3 x H x W pair -> B x H x W disparity (pixels); with ``return_confidence`` also the
        B x H x W peak-mass confidence, the probability within +-``confidence_radius`` px of the most
        likely disparity (0: the softmax peak). ``regression_radius``: the soft-argmin over that many
        bins either side of the most likely disparity only (:mod:`cfpnet.model.regression`; None: over
        all, the training objective). ``target`` (B x H x W ground-truth disparity, px, NaN where none;
        training only, on the fast training path): returns (disparity, B x H x W cross-entropy of the
        disparity softmax against a Laplacian of ``target_scale`` bins around the target, nats), the
        distribution loss of ``loss.ce_weight`` (:func:`cfpnet.model.fast_train.upsampled_soft_argmin_ce`)."""
        self._check_inputs(left, right)
        if confidence_radius < 0:
            raise CFPNetError(f"CFPNet confidence_radius: expected >= 0 bins, got {confidence_radius}")
        try:
            check_regression_radius(regression_radius)
        except ValueError as exc:
            raise CFPNetError(f"CFPNet {exc}") from None
        h, w = int(left.shape[-2]), int(left.shape[-1])
        left_p, top = pad_to_multiple(left)
        right_p, _ = pad_to_multiple(right)
        if target is not None:
            if return_confidence or regression_radius is not None or not self._use_fast_training(False) \
                    or self.aggregation.upsample.mode != "trilinear":
                raise CFPNetError("CFPNet: a cross-entropy target is computed on the fast training path only "
                                  "(training mode, fast_training, trilinear upsampling, no confidence or window)")
            if tuple(target.shape) != (left.shape[0], h, w):
                raise CFPNetError(f"CFPNet: target {tuple(target.shape)} does not match the images "
                                  f"{(left.shape[0], h, w)}")
            from cfpnet.model.fast_train import fast_train_disparity

            tgt = F.pad(target.float(), (0, left_p.shape[-1] - w, top, 0), value=float("nan"))
            disp, ce = fast_train_disparity(self, left_p, right_p, tgt, target_scale)
            return disp[:, top: top + h, :w], ce[:, top: top + h, :w]
        if self._use_fast():
            from cfpnet.model.fast import fast_forward

            out = fast_forward(self, left_p, right_p, return_confidence, confidence_radius, regression_radius)
        elif regression_radius is None and self._use_fast_training(return_confidence):
            from cfpnet.model.fast_train import fast_train_disparity

            out = fast_train_disparity(self, left_p, right_p)
        else:
            fl, fr = self.features(left_p, right_p)
            dv = self.config.volume_disparities
            size = (dv, int(left_p.shape[-2]), int(left_p.shape[-1]))
            cost = self.aggregation(concat_volume(fl, fr, dv // 4), size)[:, : self.config.max_disparity]
            out = disparity_regression(cost, return_confidence, confidence_radius,
                                       regression_radius=regression_radius)
        if return_confidence:
            return out[0][:, top: top + h, :w], out[1][:, top: top + h, :w]
        return out[:, top: top + h, :w]

    @torch.no_grad()
    def forward_reference(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """The naive execution of the same weights, as the authors' code runs it: each view through the
        extractor separately, the cost volume filled by a loop over disparities with in-place slice
        writes, every module unfused in eager float32, the trilinear resize always applied, softmax and
        expectation over the full volume. For tests and benchmarks (no autograd)."""
        self._check_inputs(left, right)
        h, w = int(left.shape[-2]), int(left.shape[-1])
        left_p, top = pad_to_multiple(left)
        right_p, _ = pad_to_multiple(right)
        dv = self.config.volume_disparities
        fl = self.feature_extraction(left_p)
        fr = self.feature_extraction(right_p)
        vol = concat_volume_loop(fl, fr, dv // 4)
        cost = self.aggregation.upsample.logits(self.aggregation.fuse(vol))
        size = (dv, int(left_p.shape[-2]), int(left_p.shape[-1]))
        cost = F.interpolate(cost, size=size, mode="trilinear", align_corners=False).squeeze(1)
        disp = disparity_regression(cost[:, : self.config.max_disparity])
        return disp[:, top: top + h, :w]


def count_parameters(model: torch.nn.Module) -> int:
    """Number of parameter scalars (buffers excluded)."""
    return sum(p.numel() for p in model.parameters())

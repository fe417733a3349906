"""CFP-Net: the full stereo network (feature extraction, cost volume, 3D aggregation, soft-argmin).

State-dict layout (no ``module.`` prefix; the authors' DataParallel checkpoints add one):

    feature_extraction.layer0.0.{0.weight, 1.*}                      conv0 3->32 (+BN)
    feature_extraction.layer{1,2,3}.{i}.conv1.0.{0.weight, 1.*}      BasicBlock first convbn
    feature_extraction.layer{1,2,3}.{i}.conv2.{0.weight, 1.*}        BasicBlock second convbn
    feature_extraction.layer{1,2,3}.0.downsample.{0.weight, 1.*}     1x1 strided shortcut
    feature_extraction.layer{1,2,3}_after.0.{0.weight, 1.*}          strided 3x3 shortcut paths
    feature_extraction.layer1_final.0.{0.weight, 1.*}
    feature_extraction.dilate{1..4}.{0,2}.{0.weight, 1.*}            dilated branches
    feature_extraction.branch{1..4}.1.{0.weight, 1.*}                pooling branches (index 0 = pool)
    feature_extraction.concat_dilate_pool.{0.0.weight, 0.1.*, 2.weight}   shared level fusion
    feature_extraction.lastconv.{0.0.weight, 0.1.*, 2.weight}        352->128->32 head
    dres0.0.{0.weight,1.*}; dres{1..4}.{0,2}.{0.weight,1.*}; dres5.0.{0.weight,1.*}
    conv1_1.0.*, conv2_1.0.*; deconv{3,4,5}_{1,2}.{0.weight, 1.*}
    classif{1,2}.{0.0.weight, 0.1.*, 2.weight, 2.bias}
    deconv1.{0.weight, 1.*}; deconv2.{0.weight, 1.*}  (``classify.weight`` with upsampling="trilinear")
    deconv6_1.*, deconv6_2.*  only with ``keep_unused=True``

``*`` of a BN is ``weight, bias, running_mean, running_var, num_batches_tracked``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from cfpnet.config import CFPNetConfig
from cfpnet.errors import CFPNetError
from cfpnet.model.aggregation import MatchingAggregation
from cfpnet.model.cost_volume import concat_volume, concat_volume_loop
from cfpnet.model.features import FeatureExtraction
from cfpnet.model.regression import disparity_regression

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


class CFPNet(MatchingAggregation):
    """CFP-Net. ``model(left, right)`` -> B x H x W disparity (pixels, float32, left reference).

    Inputs are B x 3 x H x W ImageNet-normalised RGB of any size: they are zero-padded top/right to
    multiples of 32 and the output cropped back. ``model(left, right, return_confidence=True,
    confidence_radius=r)`` returns ``(disparity, confidence)`` where confidence is the probability within
    +-r px of the most likely disparity (B x H x W in [0, 1]; r = 0, the default: the softmax peak
    ``max_d p(d)``). In ``eval()`` mode under ``torch.no_grad()``/``torch.inference_mode()`` with
    ``fast=True`` (default) the inference path of :mod:`cfpnet.model.fast` runs (same weights, same
    function: BN folded into convs, sub-pixel deconvolutions, the final upsampling as one sub-pixel
    convolution). In training, with autograd on, with ``fast=False``, or while tracing for ONNX export
    / ``torch.jit.trace``, the plain modules run (the exportable form of the same function).
    """

    def __init__(self, config: CFPNetConfig | None = None) -> None:
        super().__init__()
        self.config = config if config is not None else CFPNetConfig()
        self.fast = True
        self.feature_extraction = FeatureExtraction(self.config)
        self._build_aggregation(self.config, 2 * self.feature_extraction.out_channels)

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

    # -- forward ------------------------------------------------------------------------------
    def features(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both views through the shared extractor in one batch -> two B x C x H/4 x W/4 maps."""
        feats = self.feature_extraction(torch.cat([left, right], dim=0))
        return feats[: left.shape[0]], feats[left.shape[0]:]

    def forward(self, left: torch.Tensor, right: torch.Tensor, return_confidence: bool = False,
                confidence_radius: int = 0):
        """B x 3 x H x W pair -> B x H x W disparity (pixels); with ``return_confidence`` also the
        B x H x W peak-mass confidence, the probability within +-``confidence_radius`` px of the most
        likely disparity (0: the softmax peak)."""
        self._check_inputs(left, right)
        if confidence_radius < 0:
            raise CFPNetError(f"CFPNet confidence_radius: expected >= 0 bins, got {confidence_radius}")
        h, w = int(left.shape[-2]), int(left.shape[-1])
        left_p, top = pad_to_multiple(left)
        right_p, _ = pad_to_multiple(right)
        if self._use_fast():
            from cfpnet.model.fast import fast_forward

            out = fast_forward(self, left_p, right_p, return_confidence, confidence_radius)
        else:
            fl, fr = self.features(left_p, right_p)
            dv = self.config.volume_disparities
            size = (dv, int(left_p.shape[-2]), int(left_p.shape[-1]))
            cost = self.aggregate(concat_volume(fl, fr, dv // 4), size)[:, : self.config.max_disparity]
            out = disparity_regression(cost, return_confidence, confidence_radius)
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
        fused = self.fuse(vol)
        if self.upsampling == "deconv":
            cost = self.deconv2(self.deconv1(fused))
        else:
            cost = self.classify(fused)
        size = (dv, int(left_p.shape[-2]), int(left_p.shape[-1]))
        cost = F.interpolate(cost, size=size, mode="trilinear", align_corners=False).squeeze(1)
        disp = disparity_regression(cost[:, : self.config.max_disparity])
        return disp[:, top: top + h, :w]


def count_parameters(model: torch.nn.Module) -> int:
    """Number of parameter scalars (buffers excluded)."""
    return sum(p.numel() for p in model.parameters())

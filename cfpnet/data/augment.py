"""Training augmentations on sample dicts (see :mod:`cfpnet.data.datasets.base`), disparity kept consistent.

- :class:`RandomCrop`: the same window from both views, the disparity and the masks. A crop never
  changes disparity values (both views lose the same columns, so ``x_r = x_l - d`` still holds).
- :class:`ColorJitter`: brightness, contrast, saturation, gamma; with probability ``asymmetric_prob``
  each view draws its own parameters (the views of real rigs differ), else both share them.
- :class:`OccludeRight`: paste patches of the right view's mean colour into the right view. The
  left-view ground truth stays correct (the left view is unchanged; those left pixels simply have no
  visible match, as at a real occlusion), so the network learns to fill such regions from context.

No horizontal flip: flipping a pair turns the left view into a right view; doing it correctly needs
swapping the views and the right-view ground truth, which most datasets lack.

Randomness comes from torch's generator (``generator=`` or the global one, which DataLoader workers
seed), so runs are reproducible under ``torch.manual_seed``. Images come out as float32 in [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch

from cfpnet.data.datasets.base import to_float

Sample = dict[str, Any]


def _uniform(lo: float, hi: float, g: torch.Generator | None) -> float:
    return float(lo + (hi - lo) * torch.rand((), generator=g))


class Compose:
    """Apply transforms in order."""

    def __init__(self, transforms: Sequence[Callable[[Sample], Sample]]) -> None:
        self.transforms = list(transforms)

    def __call__(self, sample: Sample) -> Sample:
        for t in self.transforms:
            sample = t(sample)
        return sample


class ToFloat:
    """``uint8`` views -> float32 in [0, 1]."""

    def __call__(self, sample: Sample) -> Sample:
        return {**sample, "left": to_float(sample["left"]), "right": to_float(sample["right"])}


class RandomCrop:
    """Crop ``height x width`` at a random position (the same for every map).

    Images smaller than the crop are padded at the bottom/right: views with 0, disparity with NaN,
    masks with False.
    """

    def __init__(self, height: int, width: int, generator: torch.Generator | None = None) -> None:
        self.height, self.width, self.generator = int(height), int(width), generator

    def __call__(self, sample: Sample) -> Sample:
        h, w = sample["disparity"].shape[-2:]
        ph, pw = max(0, self.height - h), max(0, self.width - w)
        if ph or pw:
            sample = _pad(sample, ph, pw)
            h, w = h + ph, w + pw
        y0 = int(torch.randint(0, h - self.height + 1, (), generator=self.generator))
        x0 = int(torch.randint(0, w - self.width + 1, (), generator=self.generator))
        sy, sx = slice(y0, y0 + self.height), slice(x0, x0 + self.width)
        out = dict(sample)
        for k in ("left", "right"):
            out[k] = sample[k][..., sy, sx].contiguous()
        for k in ("disparity", "valid"):
            out[k] = sample[k][..., sy, sx].contiguous()
        out["masks"] = {k: m[..., sy, sx].contiguous() for k, m in sample.get("masks", {}).items()}
        out["meta"] = {**sample.get("meta", {}), "crop": (x0, y0, self.width, self.height)}
        return out


def _pad(sample: Sample, ph: int, pw: int) -> Sample:
    import torch.nn.functional as F

    out = dict(sample)
    for k in ("left", "right"):
        out[k] = F.pad(sample[k], (0, pw, 0, ph), value=0)
    out["disparity"] = F.pad(sample["disparity"], (0, pw, 0, ph), value=float("nan"))
    out["valid"] = F.pad(sample["valid"], (0, pw, 0, ph), value=False)
    out["masks"] = {k: F.pad(m, (0, pw, 0, ph), value=False) for k, m in sample.get("masks", {}).items()}
    return out


class ColorJitter:
    """Photometric jitter of each view; asymmetric (independent per view) with ``asymmetric_prob``.

    Args:
        brightness, contrast, saturation: maximum relative change (factor drawn in ``[1-s, 1+s]``).
        gamma: (min, max) gamma.
        asymmetric_prob: chance that the two views get independent parameters.
    """

    def __init__(
        self,
        brightness: float = 0.3,
        contrast: float = 0.3,
        saturation: float = 0.3,
        gamma: tuple[float, float] = (0.8, 1.2),
        asymmetric_prob: float = 0.2,
        generator: torch.Generator | None = None,
    ) -> None:
        self.brightness, self.contrast, self.saturation = brightness, contrast, saturation
        self.gamma, self.asymmetric_prob, self.generator = gamma, asymmetric_prob, generator

    def _params(self) -> tuple[float, float, float, float]:
        g = self.generator
        return (
            _uniform(1 - self.brightness, 1 + self.brightness, g),
            _uniform(1 - self.contrast, 1 + self.contrast, g),
            _uniform(1 - self.saturation, 1 + self.saturation, g),
            _uniform(*self.gamma, g),
        )

    @staticmethod
    def _apply(img: torch.Tensor, p: tuple[float, float, float, float]) -> torch.Tensor:
        """``3 x H x W`` float in [0, 1] -> jittered, clipped to [0, 1]."""
        b, c, s, gm = p
        grey = (0.299 * img[0] + 0.587 * img[1] + 0.114 * img[2]).unsqueeze(0)
        out = img * b
        out = (out - out.mean()) * c + out.mean()
        out = (out - grey * b) * s + grey * b
        return out.clamp(0, 1).pow(gm)

    def __call__(self, sample: Sample) -> Sample:
        p_left = self._params()
        asym = float(torch.rand((), generator=self.generator)) < self.asymmetric_prob
        p_right = self._params() if asym else p_left
        left, right = to_float(sample["left"]), to_float(sample["right"])
        return {**sample, "left": self._apply(left, p_left), "right": self._apply(right, p_right)}


class OccludeRight:
    """With probability ``prob``, paint 1..``max_patches`` rectangles of the right view's mean colour.

    Patch sides are drawn in ``size`` (pixels). The ground truth is unchanged (see module docstring).
    """

    def __init__(
        self,
        prob: float = 0.5,
        size: tuple[int, int] = (20, 80),
        max_patches: int = 2,
        generator: torch.Generator | None = None,
    ) -> None:
        self.prob, self.size, self.max_patches, self.generator = prob, size, max_patches, generator

    def __call__(self, sample: Sample) -> Sample:
        g = self.generator
        if float(torch.rand((), generator=g)) >= self.prob:
            return sample
        right = to_float(sample["right"]).clone()
        _, h, w = right.shape
        mean = right.mean(dim=(1, 2), keepdim=True)
        n = int(torch.randint(1, self.max_patches + 1, (), generator=g))
        boxes = []
        for _ in range(n):
            ph = min(h, int(torch.randint(self.size[0], self.size[1] + 1, (), generator=g)))
            pw = min(w, int(torch.randint(self.size[0], self.size[1] + 1, (), generator=g)))
            y0 = int(torch.randint(0, h - ph + 1, (), generator=g))
            x0 = int(torch.randint(0, w - pw + 1, (), generator=g))
            right[:, y0 : y0 + ph, x0 : x0 + pw] = mean
            boxes.append((x0, y0, pw, ph))
        meta = {**sample.get("meta", {}), "right_occlusions": boxes}
        return {**sample, "left": to_float(sample["left"]), "right": right, "meta": meta}


def training_augmentation(height: int, width: int, generator: torch.Generator | None = None) -> Compose:
    """The default training chain: crop, asymmetric colour jitter, right-view occlusions."""
    return Compose(
        [
            RandomCrop(height, width, generator),
            ColorJitter(generator=generator),
            OccludeRight(generator=generator),
            ToFloat(),
        ]
    )

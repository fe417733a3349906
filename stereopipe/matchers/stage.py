"""Building the disparity stage from a method name and options (what the pipeline config uses)."""

from __future__ import annotations

from typing import Any

from stereopipe.errors import ConfigError
from stereopipe.matchers.base import DisparityStage


def build_disparity_stage(
    method: str = "auto",
    device: str = "cpu",
    max_disparity: int | None = None,
    depth_range: tuple[float, float] | list[float] | None = None,
    weights: str | None = None,
    dtype: str = "float32",
    fusion: bool | None = None,
    sgm: dict[str, Any] | None = None,
    cfpnet: dict[str, Any] | None = None,
    **options: Any,
) -> DisparityStage:
    """A :class:`DisparityStage` for ``method`` = sgm | cfpnet | auto | compare.

    Keys of ``sgm`` / ``cfpnet`` go to :class:`~stereopipe.matchers.sgm.SGMMatcher` /
    :class:`~stereopipe.matchers.cfpnet.CFPNetMatcher`; remaining ``options`` go to the matcher the
    method names (SGM for ``sgm``, CFP-Net for ``cfpnet``). The choice and its reason are recorded in
    the report (``auto``: see :func:`stereopipe.matchers.select.select_matcher`).
    """
    from stereopipe.matchers.select import select_matcher

    sgm_options = dict(sgm or {})
    cfp_options = dict(cfpnet or {})
    if options:
        if method == "sgm":
            sgm_options.update(options)
        elif method == "cfpnet":
            cfp_options.update(options)
        else:
            raise ConfigError(
                f"disparity method '{method}': put matcher options under 'sgm:' or 'cfpnet:' "
                f"(got {', '.join(sorted(options))})"
            )
    if depth_range is not None:
        if len(depth_range) != 2:
            raise ConfigError(f"depth_range must be [z_min, z_max], got {depth_range!r}")
        depth_range = (float(depth_range[0]), float(depth_range[1]))
        sgm_options.setdefault("depth_range", depth_range)
    matcher, reason = select_matcher(
        method,
        weights,
        device=device,
        dtype=dtype,
        sgm_options=sgm_options,
        cfpnet_options=cfp_options,
        fusion=fusion,
    )
    return DisparityStage(matcher, max_disparity=max_disparity, depth_range=depth_range, reason=reason)

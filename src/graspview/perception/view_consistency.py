"""Consistency of one object's masks across posed views, and a second cut that obeys it.

A mask pixel with depth is a 3-D point; with the views' poses it projects into every other view.
Where another view sees that point (in frame, in front of its camera, not hidden behind the surface
that view measures there) the view's own mask says whether the point is the object. A pixel whose
point lands inside most of the other views' masks is the object; one that lands outside nearly
all of them (on the support, on a neighbouring book that one view's colour cut took in) is not.
A single view's mistakes are seldom made in the same place in the others, so the vote removes
them; a mistake all views share stays.

:func:`cross_view_support` counts, per pixel of a view, the other views that see its point and
those whose mask holds it. :func:`refine_views` turns the counts into certain foreground and
certain background pixels and segments each view again with them as hard constraints (the
``grabcut`` segmenter's ``certain=``): the cut then redraws the boundary with that knowledge rather
than the votes being applied pixel by pixel (a sensor's depth is a sparse dot pattern; the vote
is made on it filled over small gaps).

Pixels without depth cannot be carried to the other views and get no vote. Where the other view
has no depth at the projection (a dark or shiny surface), visibility cannot be checked and the vote
counts, as in :mod:`graspview.perception.prompt_transfer`.

Conventions: OpenCV camera frames, metres, ``T_base_cam`` the pose of each camera in the base frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.geometry.camera import project
from graspview.geometry.se3 import inv_pose, transform_points

__all__ = [
    "ViewConsistencyConfig",
    "ViewSupport",
    "cross_view_support",
    "refine_views",
]


@dataclass(frozen=True)
class ViewConsistencyConfig:
    """Tuning of the cross-view vote (metres and pixels).

    ``occlusion_m`` / ``occlusion_rel``: how much nearer another view's own surface must be to hide
    a projected point (beyond the depth error); ``fill_px``: a sparse depth is filled over gaps this
    wide before the vote; ``min_views``: fewest other views that must see a point for it to be
    judged; ``keep_share`` / ``drop_share``: a judged pixel whose point lies inside at least
    ``keep_share`` of those views' masks is certain foreground, at most ``drop_share`` certain
    background (between the two the cut decides); ``band_px``: the poses and depths carry errors
    of a few pixels, so a projection counts as inside a mask only when it lies this far inside its
    boundary, and as outside only when this far outside it (near the boundary it does not vote).
    """

    occlusion_m: float = 0.01
    occlusion_rel: float = 0.03
    fill_px: int = 3
    min_views: int = 2
    keep_share: float = 2.0 / 3.0
    drop_share: float = 1.0 / 3.0
    band_px: int = 3

    def __post_init__(self) -> None:
        for name in ("occlusion_m", "occlusion_rel"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"ViewConsistencyConfig.{name} must be >= 0, got {value}")
        if self.fill_px < 0 or self.min_views < 1 or self.band_px < 0:
            raise ValueError(
                "ViewConsistencyConfig: fill_px and band_px must be >= 0, min_views >= 1"
            )
        if not 0.0 <= self.drop_share < self.keep_share <= 1.0:
            raise ValueError(
                "ViewConsistencyConfig: need 0 <= drop_share < keep_share <= 1, got "
                f"{self.drop_share}, {self.keep_share}"
            )


@dataclass(frozen=True, eq=False)
class ViewSupport:
    """Per pixel of one view: ``seen``, the other views that see the pixel's 3-D point; ``inside``,
    those whose mask holds its projection well inside; ``outside``, those whose mask lies well
    away from it (all 0 where the pixel has no depth or lies outside the region asked about)."""

    seen: NDArray[np.int64]
    inside: NDArray[np.int64]
    outside: NDArray[np.int64]

    def constraints(
        self, config: ViewConsistencyConfig | None = None
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Certain foreground and certain background pixels by the vote (see the config)."""
        cfg = config or ViewConsistencyConfig()
        judged = self.seen >= cfg.min_views
        seen = np.maximum(self.seen, 1)
        fg = judged & (self.inside / seen >= cfg.keep_share)
        bg = judged & (self.outside / seen >= 1.0 - cfg.drop_share)
        return fg, bg


def _as_K(K: NDArray[np.float64], views: int) -> NDArray[np.float64]:
    K = np.asarray(K, dtype=np.float64)
    return np.tile(K, (views, 1, 1)) if K.shape == (3, 3) else K


def cross_view_support(
    view: int,
    region: NDArray[np.bool_],
    depths: Sequence[NDArray[np.floating[Any]] | None],
    masks: Sequence[NDArray[np.bool_] | None],
    K: NDArray[np.float64],
    T_base_cam: NDArray[np.float64],
    config: ViewConsistencyConfig | None = None,
) -> ViewSupport:
    """The vote on the pixels of ``region`` (view ``view``, input resolution) by the other views
    that have a mask (``masks[j]`` not None). ``depths``: metres per view (0 = none); ``K``: (3, 3)
    shared or (S, 3, 3) intrinsics of the input images."""
    cfg = config or ViewConsistencyConfig()
    return _support(view, region, _VoteInputs.of(depths, masks, cfg), _as_K(K, len(depths)),
                    T_base_cam, cfg)  # fmt: skip


@dataclass(frozen=True)
class _VoteInputs:
    """What every view's vote reads of the others, made once per set of views: the depths filled
    over small gaps, and each mask's core (shrunk by ``band_px``) and reach (grown by it)."""

    filled: list[NDArray[np.float64] | None]
    core: list[NDArray[np.bool_] | None]
    near: list[NDArray[np.bool_] | None]

    @staticmethod
    def of(
        depths: Sequence[NDArray[np.floating[Any]] | None],
        masks: Sequence[NDArray[np.bool_] | None],
        cfg: ViewConsistencyConfig,
    ) -> _VoteInputs:
        from scipy import ndimage

        from graspview.perception.grabcut import fill_depth

        filled = [fill_depth(d, cfg.fill_px) if d is not None else None for d in depths]
        core: list[NDArray[np.bool_] | None] = []
        near: list[NDArray[np.bool_] | None] = []
        for m in masks:
            mask = None if m is None else np.asarray(m, dtype=bool)
            if mask is not None and cfg.band_px > 0:
                core.append(ndimage.binary_erosion(mask, iterations=cfg.band_px))
                near.append(ndimage.binary_dilation(mask, iterations=cfg.band_px))
            else:
                core.append(mask)
                near.append(mask)
        return _VoteInputs(filled, core, near)


def _support(
    view: int,
    region: NDArray[np.bool_],
    inputs: _VoteInputs,
    Ks: NDArray[np.float64],
    T_base_cam: NDArray[np.float64],
    cfg: ViewConsistencyConfig,
) -> ViewSupport:
    """:func:`cross_view_support` on inputs prepared once (:class:`_VoteInputs`)."""
    S = len(inputs.filled)
    H, W = region.shape
    seen = np.zeros((H, W), np.int64)
    inside = np.zeros((H, W), np.int64)
    outside = np.zeros((H, W), np.int64)
    filled = inputs.filled
    if filled[view] is None:
        return ViewSupport(seen, inside, outside)
    zs = np.asarray(filled[view])
    rows, cols = np.nonzero(region & (zs > 0))
    if rows.size == 0:
        return ViewSupport(seen, inside, outside)
    z = zs[rows, cols]
    Kv = Ks[view]
    y = (rows - Kv[1, 2]) / Kv[1, 1] * z
    x = (cols - Kv[0, 2] - Kv[0, 1] * y / z) / Kv[0, 0] * z
    points_base = transform_points(T_base_cam[view], np.stack([x, y, z], axis=1))
    for j in range(S):
        core, near = inputs.core[j], inputs.near[j]
        if j == view or core is None or near is None:
            continue
        uv, zj = project(transform_points(inv_pose(T_base_cam[j]), points_base), Ks[j])
        ok = np.isfinite(uv).all(axis=1)
        u = np.where(ok, np.rint(uv[:, 0]), -1).astype(np.int64)
        v = np.where(ok, np.rint(uv[:, 1]), -1).astype(np.int64)
        ok &= (u >= 0) & (u < W) & (v >= 0) & (v < H)
        dj = filled[j]
        if dj is not None:
            surface = np.where(ok, np.asarray(dj)[np.clip(v, 0, H - 1), np.clip(u, 0, W - 1)], 0.0)
            hidden = (surface > 0) & (surface < zj - cfg.occlusion_m - cfg.occlusion_rel * zj)
            ok &= ~hidden
        seen[rows[ok], cols[ok]] += 1
        inside[rows[ok], cols[ok]] += core[v[ok], u[ok]]
        outside[rows[ok], cols[ok]] += ~near[v[ok], u[ok]]
    return ViewSupport(seen, inside, outside)


def refine_views(
    segmenter: Any,
    images: Sequence[NDArray[np.uint8]],
    prompts: Sequence[Any],
    depths: Sequence[NDArray[np.floating[Any]] | None],
    masks: Sequence[NDArray[np.bool_] | None],
    K: NDArray[np.float64],
    T_base_cam: NDArray[np.float64],
    config: ViewConsistencyConfig | None = None,
    cut_with_depth: bool = True,
) -> list[NDArray[np.bool_] | None]:
    """Each view with a mask and a prompt segmented again under the vote of the other views'
    ``masks`` (certain foreground / background inside the prompt's box, passed to the segmenter
    as ``certain=``). A view whose second cut is refused keeps its first mask; a view without a
    mask or prompt stays None. The segmenter must take ``depth=`` and ``certain=`` (``grabcut``);
    ``cut_with_depth=False``: the depths serve the vote only, the second cut is from colour."""
    from graspview.errors import GraspViewError
    from graspview.perception.grabcut import CertainPixels

    cfg = config or ViewConsistencyConfig()
    inputs = _VoteInputs.of(depths, masks, cfg)
    Ks = _as_K(K, len(depths))
    out: list[NDArray[np.bool_] | None] = []
    for s, image in enumerate(images):
        first = masks[s]
        if first is None or prompts[s] is None:
            out.append(first)
            continue
        H, W = image.shape[:2]
        region = _prompt_region(prompts[s], first, (H, W))
        fg, bg = _support(s, region, inputs, Ks, T_base_cam, cfg).constraints(config)
        try:
            mask = segmenter.segment(
                image,
                prompts[s],
                depth=depths[s] if cut_with_depth else None,
                certain=CertainPixels(fg, bg),
            ).mask
        except GraspViewError:
            mask = first
        out.append(mask)
    return out


def _prompt_region(prompts: Any, mask: NDArray[np.bool_], hw: tuple[int, int]) -> NDArray[np.bool_]:
    """The pixels the vote is asked about: the prompt's box, else the mask's own box."""
    H, W = hw
    boxes = np.asarray(prompts.boxes, dtype=np.float64).reshape(-1, 4)
    if len(boxes):
        x0, y0, x1, y1 = boxes[0]
    else:
        rows, cols = np.nonzero(mask)
        x0, y0, x1, y1 = cols.min(), rows.min(), cols.max() + 1, rows.max() + 1
    region = np.zeros((H, W), bool)
    region[
        int(max(0, math.floor(y0))) : int(min(H, math.ceil(y1))),
        int(max(0, math.floor(x0))) : int(min(W, math.ceil(x1))),
    ] = True
    return region

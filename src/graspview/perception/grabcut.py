"""A CPU segmenter that needs no weights: OpenCV GrabCut from a box or point prompt.

GrabCut (Rother et al., 2004) fits two colour Gaussian mixtures, one to the pixels outside the
user's box and one to those inside, and cuts the box along colour edges with a graph cut. It is a
classical method, not a learned model: results are labelled ``grabcut (cv2)``.

Prompts: a box (the first of ``prompts.boxes``) initialises the cut; foreground / background
points (``prompts.points`` with labels 1 / 0) become hard constraints (small disks). A point
without a box gets a square window around it (``point_window_fraction`` of the smaller image side)
and the point is definite foreground.

Depth refinement (``segment(..., depth=...)``): where a depth image registered to the colour image
is given, pixels on a depth discontinuity (a jump larger than ``depth_edge_m`` plus
``depth_edge_rel`` of the depth between 4-neighbours) are cut out of the mask and only the connected
part under the prompt is kept, so an object of the same colour lying *behind or in front of* the
target (a second banana, the table's shadow) no longer joins it. Pixels without depth are left to
the colour cut.

Depth as a cue of its own (``depth_seeds``, box prompts only): the sparse depth is filled over
small gaps and cut at its discontinuities; the depth-connected surface with most depth samples
inside the box initialises the foreground colour model, and the box's other surfaces the
background one, A face the colour alone gives away (the dark, shadowed side of a box) is then
modelled as the object's, because it is one surface with the lit face.

A tight box (``tight_box``, box prompts only): an object's tight box is touched by the object on
all four sides. When the cut stops short of a side, colour regions (a Felzenszwalb
over-segmentation of the crop) that lie entirely inside the box, touch the mask and reach into the
gap are added, a few rounds at most: the top face of a box, the shadowed far end of a pack of
sticks. Regions that leave the box are background by the box's definition and are never added.

Certain pixels (``segment(..., certain=CertainPixels(fg, bg))``): pixels known from outside the
image to be the object or not, e.g. by the vote of other posed views
(:mod:`graspview.perception.view_consistency`), are hard constraints of the cut, and certain
background stays background through the tight-box growth and the hole filling.

Bad prompts are refused with a typed error, never answered with a silent whole-image mask: no
prompt, an empty box, a box covering (nearly) the whole image (nothing left to model the
background from), and a point whose segment runs into the window's edges on three or more sides
(the point lies on a surface that goes on, e.g. the support, not on an object).

Only a crop around the box (``context_fraction`` of its size on each side) is processed: the
background model is fitted on that margin, which is what matters locally, and the cut of a
1280x720 image takes a fraction of the time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from graspview.perception.base import (
    EmptyMaskError,
    InvalidPromptError,
    Mask,
    Prompts,
    check_image,
)

__all__ = ["CertainPixels", "GrabCutConfig", "GrabCutSegmenter", "create"]


@dataclass(frozen=True, eq=False)
class CertainPixels:
    """Pixels known, from outside the image, to be the object (``fg``) or not (``bg``): boolean
    (H, W) masks at image resolution, hard constraints of the cut (e.g. the vote of other posed
    views, :mod:`graspview.perception.view_consistency`). Where both are set, ``bg`` wins."""

    fg: NDArray[np.bool_]
    bg: NDArray[np.bool_]


@dataclass(frozen=True)
class GrabCutConfig:
    """Tuning of :class:`GrabCutSegmenter` (pixels unless stated)."""

    iterations: int = 5
    context_fraction: float = 0.5  # crop margin around the box, as a fraction of its size
    point_window_fraction: float = 0.4  # window around a lone point, fraction of min(H, W)
    point_radius_px: int = 4  # hard-constraint disk around each prompt point
    depth_edge_m: float = 0.01  # a neighbour depth jump beyond this (+ relative part) is an edge
    depth_edge_rel: float = 0.02
    min_area_px: int = 20
    fill_holes: bool = True
    # Larger crops are cut at a reduced resolution (the mask is scaled back up): GrabCut's cost is
    # linear in pixels and dominated the RGB-D run on a 1280x720 frame (0.5-1.0 s for a ~190k px
    # crop on this shared 2-core machine), while the mask boundary moves by about one pixel.
    max_pixels: int = 80_000
    # Depth-connected surfaces seed the colour models (see the module docstring).
    depth_seeds: bool = True
    depth_fill_px: int = 3  # sparse depth (a sensor's dot pattern) is filled over gaps this wide
    # Tight-box prior (box prompts only).
    tight_box: bool = True
    tight_gap_fraction: float = 0.04  # a side counts as reached within this share of the box
    tight_rounds: int = 4
    region_scale: float = 150.0  # Felzenszwalb scale of the colour regions
    region_min_px: int = 40
    # Refusals: a box covering this share of the image leaves no background to model.
    max_box_fraction: float = 0.9

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")
        if not 0.0 <= self.context_fraction <= 5.0:
            raise ValueError(f"context_fraction must be in [0, 5], got {self.context_fraction}")
        if not 0.0 < self.point_window_fraction <= 1.0:
            raise ValueError("point_window_fraction must be in (0, 1]")
        if not 0.0 < self.max_box_fraction <= 1.0:
            raise ValueError("max_box_fraction must be in (0, 1]")
        if self.depth_fill_px < 0 or self.tight_rounds < 0:
            raise ValueError("depth_fill_px and tight_rounds must be >= 0")


class GrabCutSegmenter:
    """The ``grabcut`` segmentation backend (see the module docstring)."""

    name = "grabcut"
    #: Callers that have a registered depth image pass it as ``segment(..., depth=...)``.
    accepts_depth = True
    #: ``segment(..., certain=CertainPixels(fg, bg))`` takes hard constraints (the view vote).
    accepts_certain = True

    def __init__(self, config: GrabCutConfig | None = None, **overrides: Any) -> None:
        base = config or GrabCutConfig()
        self.config = GrabCutConfig(**{**base.__dict__, **overrides}) if overrides else base

    def segment(
        self,
        image: NDArray[np.uint8],
        prompts: Prompts,
        *,
        depth: NDArray[np.floating[Any]] | None = None,
        certain: CertainPixels | None = None,
    ) -> Mask:
        """Target mask at image resolution; ``depth`` (H, W) metres (0 = none) refines it;
        ``certain`` pixels are hard constraints of the cut."""
        cfg = self.config
        img = check_image(image)
        H, W = img.shape[:2]
        depth, points, labels = _check_prompts(prompts, depth, (H, W))
        if certain is not None and (certain.fg.shape != (H, W) or certain.bg.shape != (H, W)):
            raise ValueError(
                f"certain pixels of shape {certain.fg.shape} / {certain.bg.shape} do not match "
                f"the image {(H, W)}"
            )
        box = self._box(prompts, points, labels, H, W)
        from_box = len(np.asarray(prompts.boxes).reshape(-1, 4)) > 0
        if from_box:
            _refuse_large_box(box, (H, W), cfg.max_box_fraction)
        window = _crop_window(img, box, cfg.context_fraction)
        seeds = self._seeds(window, points, labels, depth, from_box, certain)
        gc, bgd_model, fgd_model = self._cut(window.crop, seeds.gc)
        fg = self._foreground(gc, window, seeds, from_box, (H, W))
        area = int(fg.sum())
        if area < cfg.min_area_px:
            raise EmptyMaskError(
                f"GrabCut segmented {area} px inside the prompt (fewer than {cfg.min_area_px}); "
                "is there an object inside the box? Draw it around the object or add a "
                "foreground point"
            )
        score = _colour_confidence(window.crop, fg, bgd_model, fgd_model)
        mask = np.zeros((H, W), bool)
        cx0, cy0, cx1, cy1 = window.bounds
        mask[cy0:cy1, cx0:cx1] = fg
        source = "grabcut+depth" if depth is not None else "grabcut"
        return Mask(mask=mask, score=score, source=source)

    def _seeds(
        self,
        window: _Window,
        points: NDArray[np.float64],
        labels: NDArray[np.int64],
        depth: NDArray[np.float64] | None,
        from_box: bool,
        certain: CertainPixels | None = None,
    ) -> _Seeds:
        """GrabCut's initial labels of the crop: the box probably foreground, the margin
        background, the prompt points' disks definite, depth edges probably background."""
        import cv2

        cfg = self.config
        crop = window.crop
        cx0, cy0, cx1, cy1 = window.bounds
        bx0, by0, bx1, by1 = window.box_crop
        h, w = crop.shape[:2]
        gc = np.full((h, w), cv2.GC_BGD, np.uint8)
        gc[by0:by1, bx0:bx1] = cv2.GC_PR_FGD
        inbox = gc == cv2.GC_PR_FGD
        fg_seeds = np.zeros((h, w), bool)
        bg_seeds = np.zeros((h, w), bool)
        for (u, v), lab in zip(points, labels):
            disk = _disk(h, w, u - cx0, v - cy0, cfg.point_radius_px)
            if lab == 1:
                fg_seeds |= disk
            else:
                bg_seeds |= disk
        edges = None
        if depth is not None:
            crop_depth = depth[cy0:cy1, cx0:cx1]
            edges = depth_edges(crop_depth, cfg.depth_edge_m, cfg.depth_edge_rel)
            # Discontinuities are where objects end: let the cut prefer them.
            gc[inbox & edges] = cv2.GC_PR_BGD
            if cfg.depth_seeds and from_box:
                # Box prompts only: a point's window is not tight, so its margin is not known
                # background (measured: seeding from a point lost the banana to its seed disk).
                _seed_from_depth(gc, crop_depth, inbox, fg_seeds, cfg)
        gc[fg_seeds] = cv2.GC_FGD
        gc[bg_seeds] = cv2.GC_BGD
        certain_fg = None
        if certain is not None:
            # Only inside the box: outside it is background by the box's definition already.
            certain_fg = np.asarray(certain.fg[cy0:cy1, cx0:cx1], bool) & inbox
            gc[certain_fg] = cv2.GC_FGD
            gc[np.asarray(certain.bg[cy0:cy1, cx0:cx1], bool)] = cv2.GC_BGD
            certain_fg &= gc == cv2.GC_FGD
        if w < 2 or h < 2 or not np.any((gc == cv2.GC_PR_FGD) | (gc == cv2.GC_FGD)):
            raise EmptyMaskError("the prompt box is too small to segment")
        return _Seeds(gc, fg_seeds, edges, certain_fg)

    def _cut(
        self, crop: NDArray[np.uint8], gc: NDArray[np.uint8]
    ) -> tuple[NDArray[np.uint8], NDArray[np.float64], NDArray[np.float64]]:
        """GrabCut's labels of the crop (cut at a reduced resolution when it is large) and its
        background / foreground colour models."""
        import cv2

        cfg = self.config
        h, w = crop.shape[:2]
        bgd_model = np.zeros((1, 65), np.float64)
        fgd_model = np.zeros((1, 65), np.float64)
        shrink = min(1.0, float(np.sqrt(cfg.max_pixels / float(h * w))))
        if shrink < 1.0:
            small_hw = (
                max(2, round(w * shrink)),
                max(2, round(h * shrink)),
            )  # cv2: (width, height)
            crop_cut = cv2.resize(crop, small_hw, interpolation=cv2.INTER_AREA)
            gc_cut = cv2.resize(gc, small_hw, interpolation=cv2.INTER_NEAREST)
            # Foreground points must survive the shrink (a 4 px disk may fall between samples).
            rows, cols = np.nonzero(gc == cv2.GC_FGD)
            gc_cut[
                np.minimum((rows * shrink).astype(np.int64), small_hw[1] - 1),
                np.minimum((cols * shrink).astype(np.int64), small_hw[0] - 1),
            ] = cv2.GC_FGD
        else:
            crop_cut, gc_cut = crop, gc
        # GrabCut seeds its colour mixtures by k-means from OpenCV's process-wide RNG, so the same
        # call gave a different mask after other calls (27 px of 12k on a shelf view). Seed 0 is
        # the RNG's state in a fresh process: every call now cuts as the first one did.
        cv2.setRNGSeed(0)
        try:
            cv2.grabCut(
                crop_cut,
                gc_cut,
                (0, 0, 0, 0),
                bgd_model,
                fgd_model,
                cfg.iterations,
                cv2.GC_INIT_WITH_MASK,  # the rect is ignored in mask mode
            )
        except cv2.error as exc:
            # OpenCV refuses when one side has no sample (a box covering the whole image).
            raise EmptyMaskError(f"GrabCut could not model the colours: {exc.err}") from exc
        if shrink < 1.0:
            gc_cut = cv2.resize(gc_cut, (w, h), interpolation=cv2.INTER_NEAREST)
            # Outside the box stays background at full resolution as well.
            gc_cut[gc == cv2.GC_BGD] = cv2.GC_BGD
        return np.asarray(gc_cut, dtype=np.uint8), bgd_model, fgd_model

    def _foreground(
        self,
        gc: NDArray[np.uint8],
        window: _Window,
        seeds: _Seeds,
        from_box: bool,
        image_hw: tuple[int, int],
    ) -> NDArray[np.bool_]:
        """The cut's foreground in the crop: off depth edges, the part under the prompt, grown
        to a tight box, holes filled; a point's segment that is a surface going on is refused."""
        import cv2

        cfg = self.config
        fg = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
        if seeds.edges is not None:
            fg &= ~seeds.edges
        keep = seeds.fg_seeds if seeds.certain_fg is None else seeds.fg_seeds | seeds.certain_fg
        fg = _keep_prompted_component(fg, keep, window.box_crop)
        if from_box and cfg.tight_box and cfg.tight_rounds > 0 and fg.any():
            fg = _tighten(window.crop, fg, window.box_crop, seeds.edges, cfg)
        if not from_box and fg.any():
            _refuse_surface(fg, window.box_crop, image_hw, window.bounds[:2])
            if fg.sum() <= 2 * seeds.fg_seeds.sum():
                raise EmptyMaskError(
                    f"the segment under the prompt point is no larger than the click itself "
                    f"({int(fg.sum())} px): its colour is the surroundings' (a surface that goes "
                    "on, such as the support), not an object's; click on the object or draw a box"
                )
        if cfg.fill_holes and fg.any():
            # Enclosed holes (a label, a highlight, a depth edge inside the object) are the object.
            fg = ndimage.binary_fill_holes(fg)
        if seeds.certain_fg is not None and fg.any():
            # Certain background stays background after the tight-box growth and the hole fill.
            fg &= gc != cv2.GC_BGD
            fg = _keep_prompted_component(fg, keep, window.box_crop)
        return fg

    def _box(
        self,
        prompts: Prompts,
        points: NDArray[np.float64],
        labels: NDArray[np.int64],
        H: int,
        W: int,
    ) -> tuple[int, int, int, int]:
        """Integer box ``[x0, y0, x1)`` x ``[y0, y1)`` inside the image."""
        boxes = np.asarray(prompts.boxes, dtype=np.float64).reshape(-1, 4)
        if len(boxes):
            b = boxes[0]
            if not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1]:
                raise InvalidPromptError(
                    f"prompt box must be [x0, y0, x1, y1] with x1 > x0, y1 > y0: {b}"
                )
        else:
            fg = points[labels == 1]
            if len(fg) == 0:
                raise InvalidPromptError(
                    "a point prompt needs at least one foreground point (label 1)"
                )
            half = 0.5 * self.config.point_window_fraction * min(H, W)
            lo, hi = fg.min(axis=0) - half, fg.max(axis=0) + half
            b = np.array([lo[0], lo[1], hi[0], hi[1]])
        x0 = int(np.clip(np.floor(b[0]), 0, W - 1))
        y0 = int(np.clip(np.floor(b[1]), 0, H - 1))
        x1 = int(np.clip(np.ceil(b[2]), x0 + 1, W))
        y1 = int(np.clip(np.ceil(b[3]), y0 + 1, H))
        if x1 - x0 < 3 or y1 - y0 < 3:
            raise EmptyMaskError(f"the prompt box [{x0}, {y0}, {x1}, {y1}] is under 3 px wide")
        return x0, y0, x1, y1


@dataclass(frozen=True)
class _Window:
    """The crop GrabCut works on (BGR), its bounds ``(cx0, cy0, cx1, cy1)`` in the image and
    the prompt box in crop pixels."""

    crop: NDArray[np.uint8]
    bounds: tuple[int, int, int, int]
    box_crop: tuple[int, int, int, int]


@dataclass(frozen=True)
class _Seeds:
    """GrabCut's initial labels of the crop, the foreground points' disks, the depth edges."""

    gc: NDArray[np.uint8]
    fg_seeds: NDArray[np.bool_]
    edges: NDArray[np.bool_] | None
    certain_fg: NDArray[np.bool_] | None = None


def _check_prompts(
    prompts: Prompts, depth: NDArray[np.floating[Any]] | None, image_hw: tuple[int, int]
) -> tuple[NDArray[np.float64] | None, NDArray[np.float64], NDArray[np.int64]]:
    """The depth (float64) and the prompt points and labels, checked against the image."""
    H, W = image_hw
    if prompts.empty:
        raise InvalidPromptError("grabcut needs a box or point prompt; got no prompts")
    if depth is not None:
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != (H, W):
            raise ValueError(f"depth shape {depth.shape} does not match the image {(H, W)}")
    points = np.asarray(prompts.points, dtype=np.float64).reshape(-1, 2)
    labels = np.asarray(prompts.point_labels, dtype=np.int64).reshape(-1)
    if labels.size != len(points):
        raise InvalidPromptError(f"{len(points)} prompt points but {labels.size} point labels")
    return depth, points, labels


def _refuse_large_box(
    box: tuple[int, int, int, int], image_hw: tuple[int, int], max_box_fraction: float
) -> None:
    """Refuse a prompt box that leaves too little of the image outside it for the background."""
    x0, y0, x1, y1 = box
    H, W = image_hw
    if (x1 - x0) * (y1 - y0) > max_box_fraction * H * W:
        raise InvalidPromptError(
            f"the prompt box [{x0}, {y0}, {x1}, {y1}] covers "
            f"{(x1 - x0) * (y1 - y0) / (H * W):.0%} of the {W}x{H} image: nothing is left "
            "outside it to model the background from; draw the box around the object"
        )


def _crop_window(
    img: NDArray[np.uint8], box: tuple[int, int, int, int], context_fraction: float
) -> _Window:
    """The box with a margin of context: GrabCut's background model comes from the margin."""
    H, W = img.shape[:2]
    x0, y0, x1, y1 = box
    mx = round(context_fraction * (x1 - x0)) + 2
    my = round(context_fraction * (y1 - y0)) + 2
    cx0, cy0 = max(0, x0 - mx), max(0, y0 - my)
    cx1, cy1 = min(W, x1 + mx), min(H, y1 + my)
    crop: NDArray[np.uint8] = np.ascontiguousarray(img[cy0:cy1, cx0:cx1, ::-1])  # BGR
    box_crop = (x0 - cx0, y0 - cy0, x1 - cx0, y1 - cy0)
    return _Window(crop, (cx0, cy0, cx1, cy1), box_crop)


def depth_edges(
    depth: NDArray[np.floating[Any]], jump_m: float, jump_rel: float
) -> NDArray[np.bool_]:
    """Pixels with a valid depth whose 4-neighbour (also valid) is nearer or farther by more than
    ``jump_m + jump_rel * depth``: both sides of the discontinuity are marked."""
    d = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    edges = np.zeros(d.shape, bool)
    for axis in (0, 1):
        a = np.take(d, range(d.shape[axis] - 1), axis=axis)
        b = np.take(d, range(1, d.shape[axis]), axis=axis)
        va = np.take(valid, range(d.shape[axis] - 1), axis=axis)
        vb = np.take(valid, range(1, d.shape[axis]), axis=axis)
        jump = va & vb & (np.abs(a - b) > jump_m + jump_rel * np.minimum(a, b))
        if axis == 0:
            edges[:-1] |= jump
            edges[1:] |= jump
        else:
            edges[:, :-1] |= jump
            edges[:, 1:] |= jump
    return edges


def fill_depth(depth: NDArray[np.floating[Any]], max_gap_px: int) -> NDArray[np.float64]:
    """Each pixel without depth takes its nearest valid pixel's depth when that is at most
    ``max_gap_px`` away (a sensor's dot pattern becomes a surface); others stay 0."""
    d = np.where(np.isfinite(depth), np.asarray(depth, dtype=np.float64), 0.0)
    valid = d > 0
    if not valid.any():
        return np.zeros(d.shape)
    dist, (rows, cols) = ndimage.distance_transform_edt(~valid, return_indices=True)
    out = d[rows, cols]
    out[dist > max_gap_px] = 0.0
    return np.asarray(out, dtype=np.float64)


def _seed_from_depth(
    gc: NDArray[np.uint8],
    depth: NDArray[np.floating[Any]],
    inbox: NDArray[np.bool_],
    fg_seeds: NDArray[np.bool_],
    cfg: GrabCutConfig,
) -> None:
    """Initialise the cut's labels from depth-connected surfaces (in place): the surface under the
    foreground points (else the one with most depth samples inside the box) is probably the
    object, its interior certainly; the box's other surfaces probably background."""
    import cv2

    filled = fill_depth(depth, cfg.depth_fill_px)
    surface = (filled > 0) & ~depth_edges(filled, cfg.depth_edge_m, cfg.depth_edge_rel) & inbox
    measured = np.isfinite(depth) & (np.asarray(depth) > 0)
    # The support (and walls) go on outside the box: planes fitted on the margin's depth are
    # background structure, and the object's surface is what is left of the box after them.
    for plane in _margin_planes(np.where(measured & ~inbox, depth, 0.0), cfg):
        surface &= ~_on_plane(filled, plane, cfg)
    labels, n = ndimage.label(surface)
    if n == 0:
        return
    chosen = np.unique(labels[fg_seeds & surface]) if fg_seeds.any() else np.zeros(0, int)
    chosen = chosen[chosen > 0]
    if chosen.size:
        target = np.isin(labels, chosen)
    else:
        counts = np.bincount(labels[measured & surface], minlength=n + 1)
        counts[0] = 0
        if counts.max() == 0:
            return
        target = labels == int(np.argmax(counts))
    if target.sum() < 0.05 * inbox.sum():
        return  # no surface worth trusting: the colour cut alone decides
    gc[inbox & (filled > 0) & ~target] = cv2.GC_PR_BGD
    gc[target] = cv2.GC_PR_FGD
    gc[ndimage.binary_erosion(target, iterations=2) & measured] = cv2.GC_FGD


def _margin_planes(
    depth: NDArray[np.floating[Any]], cfg: GrabCutConfig, max_planes: int = 2
) -> list[NDArray[np.float64]]:
    """Up to ``max_planes`` planes through the given depth samples, each holding at least 15 % of
    them, by RANSAC on ``1/z = a u + b v + c`` (a 3-D plane seen by a pinhole camera; no
    intrinsics needed). Seeded, so the same input gives the same planes."""
    rows, cols = np.nonzero(np.asarray(depth) > 0)
    rng = np.random.default_rng(0)
    if len(rows) > 3000:
        keep = rng.choice(len(rows), 3000, replace=False)
        rows, cols = rows[keep], cols[keep]
    z = np.asarray(depth, dtype=np.float64)[rows, cols]
    A = np.stack([cols, rows, np.ones_like(cols)], axis=1).astype(np.float64)
    inv = 1.0 / np.maximum(z, 1e-6)
    left = np.ones(len(z), bool)
    planes: list[NDArray[np.float64]] = []
    for _ in range(max_planes):
        idx = np.nonzero(left)[0]
        if len(idx) < max(30, 0.15 * len(z)):
            break
        best: NDArray[np.bool_] | None = None
        samples = rng.choice(idx, (100, 3))
        for s in samples:
            try:
                coef = np.linalg.solve(A[s], inv[s])
            except np.linalg.LinAlgError:
                continue
            z_fit = 1.0 / np.maximum(A[idx] @ coef, 1e-6)
            inl = np.abs(z_fit - z[idx]) < cfg.depth_edge_m + cfg.depth_edge_rel * z[idx] / 2
            if best is None or inl.sum() > best.sum():
                best = inl
        if best is None or best.sum() < 0.15 * len(z):
            break
        members = idx[best]
        coef = np.linalg.lstsq(A[members], inv[members], rcond=None)[0]
        planes.append(np.asarray(coef, dtype=np.float64))
        left[members] = False
    return planes


def _on_plane(
    depth: NDArray[np.floating[Any]], plane: NDArray[np.float64], cfg: GrabCutConfig
) -> NDArray[np.bool_]:
    h, w = depth.shape
    rows, cols = np.mgrid[:h, :w]
    z_fit = 1.0 / np.maximum(plane[0] * cols + plane[1] * rows + plane[2], 1e-6)
    d = np.asarray(depth, dtype=np.float64)
    return (d > 0) & (np.abs(z_fit - d) < cfg.depth_edge_m + cfg.depth_edge_rel * d / 2)


def _tighten(
    crop_bgr: NDArray[np.uint8],
    fg: NDArray[np.bool_],
    box: tuple[int, int, int, int],
    edges: NDArray[np.bool_] | None,
    cfg: GrabCutConfig,
) -> NDArray[np.bool_]:
    """The tight-box prior (see the module docstring): add colour regions lying inside the box,
    touching the mask and reaching into the gap between the mask and a side it does not reach."""
    from skimage.segmentation import felzenszwalb

    x0, y0, x1, y1 = box
    h, w = fg.shape
    inbox = np.zeros((h, w), bool)
    inbox[y0:y1, x0:x1] = True
    shrink = min(1.0, float(np.sqrt(cfg.max_pixels / float(h * w))))
    small = crop_bgr
    if shrink < 1.0:
        import cv2

        size = (max(2, round(w * shrink)), max(2, round(h * shrink)))
        small = cv2.resize(crop_bgr, size, interpolation=cv2.INTER_AREA)
    regions = felzenszwalb(
        small[..., ::-1], scale=cfg.region_scale, sigma=0.8, min_size=cfg.region_min_px
    )
    if shrink < 1.0:
        import cv2

        regions = cv2.resize(
            regions.astype(np.int32), (w, h), interpolation=cv2.INTER_NEAREST
        ).astype(np.int64)
    flat = regions.ravel()
    n = int(flat.max()) + 1
    size = np.bincount(flat, minlength=n)
    inside = np.bincount(flat, weights=inbox.ravel(), minlength=n)
    candidate = inside >= 0.95 * size
    if edges is not None:
        # A region lying across a depth discontinuity is two surfaces: not evidence of one object.
        candidate &= np.bincount(flat, weights=edges.ravel(), minlength=n) <= 0.2 * size
    bh, bw = y1 - y0, x1 - x0
    for _ in range(cfg.tight_rounds):
        rows, cols = np.nonzero(fg)
        gaps = {
            "top": (rows.min() - y0, bh),
            "bottom": (y1 - 1 - rows.max(), bh),
            "left": (cols.min() - x0, bw),
            "right": (x1 - 1 - cols.max(), bw),
        }
        strip = np.zeros((h, w), bool)
        for side, (gap, extent) in gaps.items():
            if gap <= max(3.0, cfg.tight_gap_fraction * extent):
                continue
            if side == "top":
                strip[y0 : rows.min(), x0:x1] = True
            elif side == "bottom":
                strip[rows.max() + 1 : y1, x0:x1] = True
            elif side == "left":
                strip[y0:y1, x0 : cols.min()] = True
            else:
                strip[y0:y1, cols.max() + 1 : x1] = True
        if not strip.any():
            break
        ring = ndimage.binary_dilation(fg, iterations=2) & ~fg
        if edges is not None:
            # Across a depth discontinuity a neighbouring region is another surface.
            ring &= ~ndimage.binary_dilation(edges, iterations=2)
        in_strip = np.bincount(flat, weights=strip.ravel(), minlength=n) > 0
        in_fg = np.bincount(flat, weights=fg.ravel(), minlength=n)
        touching = np.zeros(n, bool)
        touching[np.unique(regions[ring])] = True
        add = candidate & touching & in_strip & (in_fg < 0.5 * size)
        if not add.any():
            break
        fg = fg | add[regions]
    return fg


def _refuse_surface(
    fg: NDArray[np.bool_],
    window: tuple[int, int, int, int],
    image_hw: tuple[int, int],
    offset: tuple[int, int],
) -> None:
    """A point's segment that runs into three or more sides of its window (sides that are not the
    image's own border) is a surface that goes on (the support, a wall), not an object."""
    x0, y0, x1, y1 = window
    H, W = image_hw
    ox, oy = offset
    band = 2
    sides = {
        "top": (fg[y0 : y0 + band, x0:x1].any(), oy + y0 > 0),
        "bottom": (fg[y1 - band : y1, x0:x1].any(), oy + y1 < H),
        "left": (fg[y0:y1, x0 : x0 + band].any(), ox + x0 > 0),
        "right": (fg[y0:y1, x1 - band : x1].any(), ox + x1 < W),
    }
    touched = [name for name, (hit, inner) in sides.items() if hit and inner]
    if len(touched) >= 3:
        raise EmptyMaskError(
            f"the segment under the prompt point runs into the {', '.join(touched)} edges of its "
            "search window: the point seems to lie on a surface that goes on (the support or a "
            "wall), not on an object; click on the object or draw a box around it"
        )


def _disk(h: int, w: int, u: float, v: float, radius: int) -> NDArray[np.bool_]:
    rows, cols = np.ogrid[:h, :w]
    return (cols - u) ** 2 + (rows - v) ** 2 <= radius**2


def _keep_prompted_component(
    fg: NDArray[np.bool_], seeds: NDArray[np.bool_], box: tuple[int, int, int, int]
) -> NDArray[np.bool_]:
    """The connected component(s) under the foreground points, else the largest inside the box."""
    labels, n = ndimage.label(fg)
    if n <= 1:
        return fg
    if seeds.any():
        chosen = np.unique(labels[seeds & fg])
        chosen = chosen[chosen > 0]
        if chosen.size:
            return np.isin(labels, chosen)
    x0, y0, x1, y1 = box
    inside = labels[y0:y1, x0:x1]
    counts = np.bincount(inside.ravel(), minlength=n + 1)
    counts[0] = 0
    return labels == int(np.argmax(counts))


def _gmm_log_density(
    pixels: NDArray[np.float64], model: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Log density of BGR pixels (N, 3) under OpenCV's 5-component GrabCut GMM (1, 65) layout:
    5 weights, 5 x 3 means, 5 x 9 covariances."""
    m = model.reshape(-1)
    k = 5
    weights = m[:k]
    means = m[k : k + 3 * k].reshape(k, 3)
    covs = m[k + 3 * k :].reshape(k, 3, 3)
    out = np.full(len(pixels), -np.inf)
    for c in range(k):
        if weights[c] <= 0:
            continue
        cov = covs[c] + 1e-6 * np.eye(3)
        inv = np.linalg.inv(cov)
        diff = pixels - means[c]
        maha = np.einsum("ni,ij,nj->n", diff, inv, diff)
        logdet = float(np.linalg.slogdet(cov)[1])
        comp = np.log(weights[c]) - 0.5 * (maha + logdet + 3 * np.log(2 * np.pi))
        out = np.logaddexp(out, comp)
    return out


def _colour_confidence(
    crop_bgr: NDArray[np.uint8],
    fg: NDArray[np.bool_],
    bgd_model: NDArray[np.float64],
    fgd_model: NDArray[np.float64],
) -> float:
    """Mean posterior P(foreground | colour) over the mask under the two fitted GMMs (equal
    priors): near 1 when the object's colours are unlike the surroundings', 0.5 when they are
    indistinguishable. A measured confidence, not a calibrated probability."""
    pix = crop_bgr[fg].astype(np.float64)
    if len(pix) > 20000:
        pix = pix[np.random.default_rng(0).choice(len(pix), 20000, replace=False)]
    log_f = _gmm_log_density(pix, fgd_model)
    log_b = _gmm_log_density(pix, bgd_model)
    with np.errstate(over="ignore", invalid="ignore"):
        posterior = 1.0 / (1.0 + np.exp(np.clip(log_b - log_f, -50, 50)))
    return float(np.nanmean(posterior)) if len(posterior) else 0.0


def create(**options: Any) -> GrabCutSegmenter:
    """Registry factory: ``GrabCutSegmenter(**options)`` (options: GrabCutConfig fields)."""
    return GrabCutSegmenter(**options)

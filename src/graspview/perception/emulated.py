"""``emulated`` geometry: what a VGGT-like model would return, made from the simulator's true depth.

The simulator knows the exact depth of every view; a learned multi-view model does not. This
backend turns the truth into output with the *semantics and failure modes* of VGGT so that the
rest of the pipeline (scale recovery, fusion, grasping) meets the same problems it meets with the
real model, on a CPU and with no weights:

- the model grid: 518 pixels wide, height rounded to a multiple of the 14-pixel patch (VGGT's
  ``load_and_preprocess_images`` "crop" mode; taller images are centre-cropped to 518);
- world = the first input camera, ``T_cam_model[0] = I``;
- an unknown global scale: VGGT normalises its training geometry by the mean Euclidean distance of
  all valid points (all views, in the first camera's frame) to the origin, so its output is in those
  units. We divide by the same quantity; ``EmulatedResult.scale_m_per_unit`` is that distance;
- pose errors on every non-reference view (rotation, translation direction, translation length);
- depth errors: a smooth relative error field plus per-pixel noise;
- smoothing at depth discontinuities, which makes "flying pixels" between foreground and
  background (a regression head interpolates across edges), with lower confidence there;
- a configurable treatment of transparent objects (see :class:`TransparentMode`); by default a
  misjudged surface: a 3 % error field that varies over one 14-pixel patch, drawn per view.

Default error sizes and where they come from
--------------------------------------------
VGGT: Wang et al., "VGGT: Visual Geometry Grounded Transformer", CVPR 2025, arXiv:2503.11651.
- Camera pose (their Table 1, row "Ours (Feed-Forward)", checked against the paper's text):
  VGGT reaches AUC@30 of 85.3 on RealEstate10K (unseen in training) and 88.2 on CO3Dv2. AUC@30
  integrates, over thresholds up to 30 degrees, the share of image pairs whose *larger* of the
  rotation error and the translation-direction error is under the threshold. If that error were
  a constant e, AUC@30 ~ 1 - e/30, i.e. e ~ 3.5-4.4 degrees.
  We take a mean rotation error of ~1.6 degrees (sigma 1.0 per axis-angle component) and a mean
  translation-direction error of ~3.1 degrees (sigma 2.5 per tangent component), so that the larger
  of the two is ~3.5 degrees. Splitting the budget so that rotation is the smaller error is OUR
  ASSUMPTION (it is the usual pattern in relative-pose benchmarks), not a published VGGT figure.
- Translation length: no published figure separates VGGT's camera-translation length error from
  its depth scale. ASSUMPTION: 1% relative (sigma), independent per view.
- Depth (their Table 2, checked against the paper's text): on DTU, with no ground-truth cameras,
  a Chamfer "overall" of 0.382 mm (accuracy 0.389, completeness 0.374) from dense views of
  objects roughly 0.5-0.8 m away, well under 0.1% of the range. Two wrist views of a cluttered
  table are much harder, so our defaults are an ASSUMPTION chosen to be conservative: a smooth
  relative error of 1% (sigma) plus 0.5% per-pixel noise.
- Edge smoothing: ASSUMPTION of a 2-pixel band (at the 518-wide grid) on each side of any jump of
  more than 3% in depth, where depth is replaced by a local average; confidence drops there.
Change any of these through :class:`EmulationNoise`; ``EmulationNoise.none()`` turns all off.
"""

from __future__ import annotations

import enum
import zlib
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from graspview.geometry.camera import check_intrinsics, scale_intrinsics
from graspview.geometry.se3 import axis_angle_to_matrix, check_pose, inv_pose, make_pose
from graspview.perception.base import (
    InvalidImageError,
    Reconstruction,
    ReconstructionHints,
    check_image,
)
from graspview.robots.base import GroundTruth

VGGT_GRID_WIDTH = 518
VGGT_PATCH = 14
# VGGT's depth confidence is 1 + exp(x) >= 1; these are the values we give clean, edge, filled
# (no true depth) and transparent pixels. Only their order matters to consumers.
CONF_CLEAN = 5.0
CONF_MIN = 1.0


class TransparentMode(str, enum.Enum):
    """How the emulated model treats transparent objects (ObjectInfo.transparent).

    ``SURFACE`` (default, ASSUMPTION): like VGGT on glass in practice, the learned model recovers
    the outer surface from RGB cues (outline, highlights, refraction), with an extra depth error
    (``EmulationNoise.transparent_depth_rel``, varying over ``transparent_correlation_px``) and
    low confidence. ``SEE_THROUGH``: the model
    reports the surface behind the object, approximated by filling the object's pixels with the
    depth of the nearest non-transparent pixel (a pessimistic case). ``EXACT``: no special
    treatment (the simulator's depth of the surface, with the ordinary noise).
    """

    SURFACE = "surface"
    SEE_THROUGH = "see_through"
    EXACT = "exact"


@dataclass(frozen=True)
class EmulationNoise:
    """Sizes of the emulated errors; defaults and their sources are in the module docstring."""

    rotation_sigma_deg: float = 1.0
    translation_direction_sigma_deg: float = 2.5
    translation_length_rel: float = 0.01
    depth_smooth_rel: float = 0.01
    depth_pixel_rel: float = 0.005
    depth_smooth_cells: int = 4  # the smooth field is drawn on a coarse grid of this many cells
    edge_jump_rel: float = 0.03
    edge_band_px: int = 2
    transparent_depth_rel: float = 0.03
    transparent_mode: TransparentMode = TransparentMode.SURFACE
    # The transparent error varies over this many grid pixels (0: independently per pixel).
    transparent_correlation_px: int = VGGT_PATCH

    def __post_init__(self) -> None:
        for name in (
            "rotation_sigma_deg",
            "translation_direction_sigma_deg",
            "translation_length_rel",
            "depth_smooth_rel",
            "depth_pixel_rel",
            "edge_jump_rel",
            "transparent_depth_rel",
        ):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"EmulationNoise.{name} must be finite and >= 0, got {value}")
        if self.edge_band_px < 0 or self.depth_smooth_cells < 1:
            raise ValueError("EmulationNoise.edge_band_px must be >= 0, depth_smooth_cells >= 1")
        if self.transparent_correlation_px < 0:
            raise ValueError("EmulationNoise.transparent_correlation_px must be >= 0")
        object.__setattr__(self, "transparent_mode", TransparentMode(self.transparent_mode))

    @classmethod
    def none(cls) -> EmulationNoise:
        """No errors at all: the truth at the model grid, in VGGT's normalised units."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 4, 0.0, 0, 0.0, TransparentMode.EXACT, VGGT_PATCH)


@dataclass(frozen=True)
class EmulatedResult:
    """The reconstruction plus the truths the emulator knows (for experiments and tests).

    scale_m_per_unit: metres per model unit (the VGGT normalisation distance), i.e. the lambda that
    scale recovery should find. T_cam_model_true: the error-free poses in model units.
    """

    reconstruction: Reconstruction
    scale_m_per_unit: float
    T_cam_model_true: NDArray[np.float64]


def vggt_grid_hw(input_hw: tuple[int, int]) -> tuple[int, int]:
    """VGGT's "crop" preprocessing size: width 518, height rounded to patch 14 (<= 518)."""
    H, W = int(input_hw[0]), int(input_hw[1])
    if H < 2 or W < 2:
        raise InvalidImageError(f"image size {input_hw} is too small")
    height = round(H * (VGGT_GRID_WIDTH / W) / VGGT_PATCH) * VGGT_PATCH
    return min(max(height, VGGT_PATCH), VGGT_GRID_WIDTH), VGGT_GRID_WIDTH


@dataclass(frozen=True)
class GridSampling:
    """Where each model-grid pixel falls in the input image.

    rows/cols: (H,) and (W,) continuous input coordinates of grid pixel centres; K_grid: grid
    intrinsics; grid_hw: the grid size. Resizing to (518 x round14(H*518/W)) scales x and y
    slightly differently; when that height exceeds 518 the centre 518 rows are kept, as VGGT's crop
    mode does.
    """

    rows: NDArray[np.float64]
    cols: NDArray[np.float64]
    K_grid: NDArray[np.float64]
    grid_hw: tuple[int, int]

    def nearest(self, image: NDArray) -> NDArray:
        """Nearest-pixel resampling of an (H, W, ...) input array to the grid (masks, labels)."""
        H, W = image.shape[:2]
        r = np.clip(np.round(self.rows), 0, H - 1).astype(np.intp)
        c = np.clip(np.round(self.cols), 0, W - 1).astype(np.intp)
        return image[np.ix_(r, c)]

    def depth(self, depth: NDArray, jump_rel: float = 0.01) -> NDArray[np.float64]:
        """Bilinear depth at the grid pixel centres, nearest where the four neighbours disagree
        by more than ``jump_rel`` (so no sample is blended across an occlusion edge)."""
        z = np.asarray(depth, dtype=np.float64)
        H, W = z.shape
        r = np.clip(self.rows, 0, H - 1)
        c = np.clip(self.cols, 0, W - 1)
        r0 = np.minimum(np.floor(r).astype(np.intp), H - 2)
        c0 = np.minimum(np.floor(c).astype(np.intp), W - 2)
        fr = (r - r0)[:, None]
        fc = (c - c0)[None, :]
        z00 = z[np.ix_(r0, c0)]
        z01 = z[np.ix_(r0, c0 + 1)]
        z10 = z[np.ix_(r0 + 1, c0)]
        z11 = z[np.ix_(r0 + 1, c0 + 1)]
        with np.errstate(invalid="ignore"):
            bilinear = (1 - fr) * ((1 - fc) * z00 + fc * z01) + fr * ((1 - fc) * z10 + fc * z11)
            quad = np.stack([z00, z01, z10, z11])
            lo, hi = quad.min(axis=0), quad.max(axis=0)
            smooth = np.isfinite(lo) & np.isfinite(hi) & (lo > 0) & (hi <= lo * (1 + jump_rel))
        return np.where(smooth, bilinear, self.nearest(z))


def vggt_grid_sampling(input_hw: tuple[int, int], K_input: NDArray[np.float64]) -> GridSampling:
    """How VGGT's crop-mode preprocessing maps an input image of ``input_hw`` onto its grid."""
    H, W = int(input_hw[0]), int(input_hw[1])
    resized_h = round(H * (VGGT_GRID_WIDTH / W) / VGGT_PATCH) * VGGT_PATCH
    grid_h, grid_w = vggt_grid_hw(input_hw)
    K_grid = scale_intrinsics(K_input, (H, W), (resized_h, grid_w))
    crop_top = (resized_h - grid_h) // 2
    K_grid[1, 2] -= crop_top
    sy, sx = resized_h / H, grid_w / W
    rows = np.asarray((np.arange(grid_h) + crop_top + 0.5) / sy - 0.5, dtype=np.float64)
    cols = np.asarray((np.arange(grid_w) + 0.5) / sx - 0.5, dtype=np.float64)
    return GridSampling(rows, cols, K_grid, (grid_h, grid_w))


def _nearest_fill(values: NDArray[np.float64], valid: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Copy the value of the nearest valid pixel into every invalid one."""
    from scipy.ndimage import distance_transform_edt

    if valid.all():
        return values
    _, (ii, jj) = distance_transform_edt(~valid, return_indices=True)
    return values[ii, jj]


def _discontinuities(depth: NDArray[np.float64], jump_rel: float) -> NDArray[np.bool_]:
    """Pixels with a 4-neighbour whose depth differs by more than ``jump_rel`` (relative)."""
    edges = np.zeros(depth.shape, dtype=bool)
    dy = np.abs(np.diff(depth, axis=0)) > jump_rel * np.minimum(depth[1:], depth[:-1])
    dx = np.abs(np.diff(depth, axis=1)) > jump_rel * np.minimum(depth[:, 1:], depth[:, :-1])
    edges[1:] |= dy
    edges[:-1] |= dy
    edges[:, 1:] |= dx
    edges[:, :-1] |= dx
    return edges


def _smooth_field(
    rng: np.random.Generator, hw: tuple[int, int], cells: int, sigma: float
) -> NDArray[np.float64]:
    """A smooth random relative-error field: Gaussian values on a coarse grid, bicubic upsampled."""
    import cv2

    H, W = hw
    coarse_h = max(2, round(cells * H / max(H, W)) + 1)
    coarse_w = max(2, round(cells * W / max(H, W)) + 1)
    coarse = rng.normal(0.0, sigma, size=(coarse_h, coarse_w)).astype(np.float32)
    return cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC).astype(np.float64)


def _random_rotation(rng: np.random.Generator, sigma_rad: float) -> NDArray[np.float64]:
    """A rotation whose axis-angle vector has i.i.d. N(0, sigma) components."""
    w = rng.normal(0.0, sigma_rad, size=3)
    angle = float(np.linalg.norm(w))
    return np.eye(3) if angle < 1e-15 else axis_angle_to_matrix(w, angle)


def _perturb_direction(
    rng: np.random.Generator, v: NDArray[np.float64], sigma_rad: float
) -> NDArray[np.float64]:
    """Rotate ``v`` by a random tangent-plane angle (2-D Gaussian, sigma per component)."""
    n = float(np.linalg.norm(v))
    if n < 1e-12 or sigma_rad == 0.0:
        return v.copy()
    d = v / n
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    a, b = rng.normal(0.0, sigma_rad, size=2)
    axis = a * e1 + b * e2
    angle = float(np.linalg.norm(axis))
    if angle < 1e-15:
        return v.copy()
    return axis_angle_to_matrix(axis, angle) @ v


class EmulatedGeometry:
    """The ``emulated`` Reconstructor (simulation only: it needs ``ReconstructionHints.truth``).

    ``transparent_names``: body names of transparent objects (``ObjectInfo.transparent``);
    ``objects``: alternatively the ObjectInfo records themselves. Deterministic: the noise is drawn
    from a generator seeded by ``seed`` and a checksum of the true depths, so the same inputs give
    the same output and different inputs get independent errors.
    """

    name = "emulated"

    def __init__(
        self,
        noise: EmulationNoise | None = None,
        *,
        seed: int = 0,
        transparent_names: Collection[str] = (),
        objects: Sequence[object] = (),
    ) -> None:
        self.noise = noise if noise is not None else EmulationNoise()
        self.seed = int(seed)
        names = set(transparent_names)
        for info in objects:
            if getattr(info, "transparent", False):
                names.add(str(info.name))  # type: ignore[attr-defined]
        self.transparent_names = frozenset(names)

    def reconstruct(
        self, images: Sequence[NDArray[np.uint8]], hints: ReconstructionHints | None = None
    ) -> Reconstruction:
        return self.emulate(images, hints).reconstruction

    # ------------------------------------------------------------------------------------------
    def _check_inputs(
        self, images: Sequence[NDArray[np.uint8]], hints: ReconstructionHints | None
    ) -> tuple[tuple[GroundTruth, ...], NDArray[np.float64], NDArray[np.float64]]:
        if len(images) == 0:
            raise InvalidImageError("emulated geometry needs at least one image")
        for i, image in enumerate(images):
            check_image(image, f"images[{i}]")
        if hints is None or hints.truth is None or hints.K is None or hints.T_base_cam is None:
            raise ValueError(
                "the 'emulated' geometry backend works only in simulation: it needs "
                "ReconstructionHints with truth, K and T_base_cam for every image"
            )
        S = len(images)
        truth = tuple(hints.truth)
        K = np.asarray(hints.K, dtype=np.float64)
        T = np.asarray(hints.T_base_cam, dtype=np.float64)
        if len(truth) != S or K.shape != (S, 3, 3) or T.shape != (S, 4, 4):
            raise ValueError(
                f"hints must cover all {S} images: got {len(truth)} truths, K {K.shape}, "
                f"T_base_cam {T.shape}"
            )
        hw = images[0].shape[:2]
        for i, (image, gt) in enumerate(zip(images, truth)):
            if image.shape[:2] != hw:
                raise InvalidImageError(f"images[{i}] is {image.shape[:2]}, images[0] is {hw}")
            if gt.depth.shape != hw or gt.segmentation.shape != hw:
                raise ValueError(
                    f"truth[{i}] depth/segmentation {gt.depth.shape}/{gt.segmentation.shape} "
                    f"do not match image size {hw}"
                )
            check_intrinsics(K[i], f"hints.K[{i}]")
        check_pose(T, "hints.T_base_cam", batch=True)
        return truth, K, T

    def emulate(
        self, images: Sequence[NDArray[np.uint8]], hints: ReconstructionHints | None = None
    ) -> EmulatedResult:
        """Emulated reconstruction of ``images`` plus the scale and poses it was made from."""
        truth, K_in, T_base_cam = self._check_inputs(images, hints)
        S = len(images)
        input_hw = (int(images[0].shape[0]), int(images[0].shape[1]))
        checksum = 0
        for gt in truth:
            checksum = zlib.crc32(np.ascontiguousarray(gt.depth).data, checksum)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, checksum]))
        grids = self._grid_truth(truth, K_in, input_hw)
        scale = _normalisation_distance(grids, T_base_cam)
        T_cam_model_true, T_cam_model = self._model_poses(rng, T_base_cam, scale)

        grid_hw = grids.grid_hw
        depth_out = np.empty((S, *grid_hw), dtype=np.float32)
        conf_out = np.empty((S, *grid_hw), dtype=np.float32)
        points_out = np.empty((S, *grid_hw, 3), dtype=np.float32)
        for s in range(S):
            z, conf = self._view_depth(
                rng, grids.depths[s] / scale, grids.valids[s], grids.transparent[s]
            )
            depth_out[s] = z
            conf_out[s] = conf
            pts_cam = _unproject_grid(z, grids.K[s])
            T_model_cam = inv_pose(T_cam_model[s])
            points_out[s] = pts_cam @ T_model_cam[:3, :3].T + T_model_cam[:3, 3]

        reconstruction = Reconstruction(
            depth=depth_out,
            confidence=conf_out,
            points_model=points_out,
            T_cam_model=T_cam_model,
            K=grids.K,
            grid_hw=grid_hw,
            input_hw=input_hw,
            is_metric=False,
            source="emulated",
        ).validate()
        return EmulatedResult(reconstruction, float(scale), T_cam_model_true)

    def _grid_truth(
        self,
        truth: tuple[GroundTruth, ...],
        K_in: NDArray[np.float64],
        input_hw: tuple[int, int],
    ) -> _GridTruth:
        """Each view's true depth, valid and transparent pixels on the model's grid."""
        depths, valids, transparent, K_grid_all = [], [], [], []
        grid_hw = vggt_grid_hw(input_hw)
        for s in range(len(truth)):
            sampling = vggt_grid_sampling(input_hw, K_in[s])
            K_grid, grid_hw = sampling.K_grid, sampling.grid_hw
            z = sampling.depth(truth[s].depth)
            seg = sampling.nearest(np.asarray(truth[s].segmentation))
            valid = np.isfinite(z) & (z > 0)
            depths.append(np.where(valid, z, 0.0))
            valids.append(valid)
            names = truth[s].object_names
            ids = [i for i, n in enumerate(names) if n in self.transparent_names]
            transparent.append(np.isin(seg, ids) if ids else np.zeros(seg.shape, dtype=bool))
            K_grid_all.append(K_grid)
        return _GridTruth(depths, valids, transparent, np.stack(K_grid_all), grid_hw)

    def _model_poses(
        self, rng: np.random.Generator, T_base_cam: NDArray[np.float64], scale: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The cameras in model units: error-free, and as the emulated model predicts them (the
        first at the identity, the others with noisy rotation and centre)."""
        noise = self.noise
        S = len(T_base_cam)
        T_cam_model_true = np.empty((S, 4, 4))
        T_cam_model = np.empty((S, 4, 4))
        for s in range(S):
            T_cams_cam0 = inv_pose(T_base_cam[s]) @ T_base_cam[0]
            T_true = make_pose(T_cams_cam0[:3, :3], T_cams_cam0[:3, 3] / scale)
            T_cam_model_true[s] = T_true
            if s == 0:
                T_cam_model[s] = np.eye(4)  # VGGT anchors the world at the first camera
                continue
            T_model_cam = inv_pose(T_true)
            R = _random_rotation(rng, np.deg2rad(noise.rotation_sigma_deg)) @ T_model_cam[:3, :3]
            centre = _perturb_direction(
                rng, T_model_cam[:3, 3], np.deg2rad(noise.translation_direction_sigma_deg)
            )
            centre = centre * (1.0 + rng.normal(0.0, noise.translation_length_rel))
            T_cam_model[s] = inv_pose(make_pose(R, centre))
        return T_cam_model_true, T_cam_model

    def _view_depth(
        self,
        rng: np.random.Generator,
        z_true: NDArray[np.float64],
        valid: NDArray[np.bool_],
        transparent: NDArray[np.bool_],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """One view's emulated depth (model units) and confidence on the grid."""
        from scipy.ndimage import binary_dilation, uniform_filter

        noise = self.noise
        if not valid.any():
            raise ValueError("a view has no valid true depth")
        # A learned model predicts depth everywhere; where the renderer had none (beyond the far
        # plane), it guesses from the neighbourhood, with minimal confidence.
        z = _nearest_fill(z_true, valid)
        conf = np.full(z.shape, CONF_CLEAN)
        if noise.transparent_mode is TransparentMode.SEE_THROUGH and transparent.any():
            opaque = valid & ~transparent
            if opaque.any():
                z = _nearest_fill(z, opaque)
        if noise.edge_band_px > 0 and noise.edge_jump_rel > 0:
            edges = _discontinuities(z, noise.edge_jump_rel)
            if edges.any():
                band = binary_dilation(edges, iterations=noise.edge_band_px)
                # The local average across an edge is exactly the flying pixel a regression head
                # produces: a point floating between the foreground and the background surface.
                size = 2 * noise.edge_band_px + 1
                z = np.where(band, uniform_filter(z, size=size, mode="nearest"), z)
                conf = np.where(band, 0.25 * CONF_CLEAN, conf)
                conf = np.where(edges, CONF_MIN + 0.1, conf)
        field = _smooth_field(rng, z.shape, noise.depth_smooth_cells, noise.depth_smooth_rel)
        rel = field + rng.normal(0.0, noise.depth_pixel_rel, size=z.shape)
        if noise.transparent_mode is TransparentMode.SURFACE and transparent.any():
            rel = rel + np.where(transparent, self._transparent_error(rng, z.shape), 0.0)
        if noise.transparent_mode is not TransparentMode.EXACT:
            conf = np.where(transparent, np.minimum(conf, 0.4 * CONF_CLEAN), conf)
        z = z * np.clip(1.0 + rel, 0.5, 1.5)
        conf = np.where(valid, conf, CONF_MIN)
        return z, conf

    def _transparent_error(
        self, rng: np.random.Generator, hw: tuple[int, int]
    ) -> NDArray[np.float64]:
        """The relative depth error on transparent pixels: a field of ``transparent_depth_rel``
        sigma that varies over ``transparent_correlation_px`` (0: white, one draw per pixel).

        WHY a field: VGGT's depth comes from a DPT head that upsamples 14-pixel patch tokens, so
        its errors are smooth within a patch; a surface it misjudges is misjudged as a surface.
        Independent draws of 3 % per pixel (13 mm at 0.45 m, neighbour to neighbour) gave the
        bottle a 4 cm thick shell of points with random normals, which no regression head makes;
        in clearing runs its own halo and the halo's completion blocked every grasp (issue 19).
        """
        sigma = self.noise.transparent_depth_rel
        step = self.noise.transparent_correlation_px
        if step <= 1:
            return rng.normal(0.0, sigma, size=hw)
        cells = max(1, round(max(hw) / step))
        return _smooth_field(rng, hw, cells, sigma)


@dataclass(frozen=True)
class _GridTruth:
    """The true depth (0 where none), its valid pixels and the transparent objects' pixels of
    every view on the model's grid, with the grid's intrinsics (S, 3, 3) and size."""

    depths: list[NDArray[np.float64]]
    valids: list[NDArray[np.bool_]]
    transparent: list[NDArray[np.bool_]]
    K: NDArray[np.float64]
    grid_hw: tuple[int, int]


def _normalisation_distance(grids: _GridTruth, T_base_cam: NDArray[np.float64]) -> float:
    """VGGT's normalisation: mean distance of all valid points, in the first camera's frame."""
    T_cam0_base = inv_pose(T_base_cam[0])
    total, count = 0.0, 0
    for s in range(len(T_base_cam)):
        pts_cam = _unproject_grid(grids.depths[s], grids.K[s])[grids.valids[s]]
        T_cam0_cams = T_cam0_base @ T_base_cam[s]
        pts0 = pts_cam @ T_cam0_cams[:3, :3].T + T_cam0_cams[:3, 3]
        total += float(np.linalg.norm(pts0, axis=1).sum())
        count += int(pts0.shape[0])
    if count == 0:
        raise ValueError("the true depth has no valid pixel in any view")
    return total / count


def _unproject_grid(depth: NDArray[np.float64], K: NDArray[np.float64]) -> NDArray[np.float64]:
    """(H, W, 3) camera-frame points of a depth map (pixel centres at integer coordinates)."""
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W]
    x = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.stack([x * depth, y * depth, depth], axis=-1)


def make_emulated_geometry(
    seed: int = 0,
    noise: EmulationNoise | None = None,
    transparent_names: Collection[str] = (),
    objects: Sequence[object] = (),
) -> EmulatedGeometry:
    """Registry factory of the ``emulated`` geometry backend."""
    return EmulatedGeometry(noise, seed=seed, transparent_names=transparent_names, objects=objects)

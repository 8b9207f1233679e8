"""``mvs`` geometry: posed multi-view stereo from RGB alone, on the CPU, no weights.

The robot knows where its wrist camera was for every image (kinematics + hand-eye), so depth can
be triangulated from pixels with classical stereo. What real images need beyond simulated ones
was measured on real posed views of a shelf (``shared/data/apc16-shelf-dev``, against the
sensor's depth): the given poses put matching pixels 3-11 px off their epipolar lines (hand-eye
error), so almost nothing matched; the objects show large flat textureless faces; exposure and
sensor noise differ between views. So, for a set of views:

1. pairs of views that share their field of view (overlap) and whose baseline moves pixels by at
   least a few pixels over the depth range (a parallax test in pixels, so "no baseline" means "no
   measurable parallax", whatever the units) are matched with SIFT, and the camera poses (and the
   focal length, optionally) are corrected by a bundle adjustment with a hand-eye error model of
   the robot's poses as the prior and its metric scale kept
   (:mod:`graspview.perception.pose_refinement`; poses that already explain the matches, as in
   simulation, are kept exactly). The matched points also bound each view's depth
   range;
2. each view takes up to ``max_neighbours`` of those views, the smallest parallax first and none
   beyond ``max_parallax_ratio`` times it (wider baselines see around occluders and distort the
   window); a pair is rectified from its poses (:mod:`graspview.perception._mvs_pairs`; not when
   the baseline runs along the line of sight) and matched with OpenCV's StereoSGBM at
   ``match_width``: semi-global aggregation along 8 directions carries the matches of textured
   pixels across flat regions, its uniqueness ratio and left-right check drop ambiguous pixels,
   and the neighbour is brought to the reference image's gain and offset first (auto exposure);
3. each view fuses its pairs: depths within ``consistency_rel`` of their median agree and are
   averaged; two pairs that disagree with no third to decide give nothing;
4. a forward-backward geometric check against each neighbour's fused depth (a pixel's 3-D point,
   projected into the neighbour, lands on a neighbour depth that projects back within
   ``consistency_px`` pixels and ``consistency_rel`` relative depth) adds a confirmation; a pixel
   needs ``min_confirmations`` (agreeing pairs plus agreeing neighbours);
5. pixels more than ``max_fill_px`` from any texture (a flat region too large for its edges to
   constrain), flat pixels whose depth no line through them interpolates between textured
   pixels on both sides (``fill_support_px``: a fill carried from one side only, like an
   object's depth spread into the empty, uniform background beside it), content that matches
   at the same pixel in every neighbour (fixed to the camera, like the gripper's fingers in a
   wrist view), pixels beside a depth jump (``edge_band_px``: windows spanning two surfaces) and
   small isolated patches (``speckle_max_px``) are dropped.

Confidence per pixel is in [0, 1]: the number of confirmations over ``min_confirmations + 1``,
capped at 1; it is 0, and depth and points are 0, wherever a step above rejects the pixel. A pixel
stereo is not sure of is dropped, never guessed.

Output is metric (``is_metric=True``): ``T_cam_model`` comes from the (corrected) poses with the
model frame = the first camera, and the correction keeps the kinematic fit at exactly lambda = 1.
``Reconstruction.K`` holds the (corrected) intrinsics of the output grid.

Bad inputs never come back as confident geometry: :meth:`MVSGeometry.stereo` reports a status per
view (:class:`MVSStatus`: ``no_baseline``, ``no_overlap``, ``low_texture``, ``no_confident_depth``)
and :meth:`MVSGeometry.reconstruct` raises :class:`StereoFailedError` (a
:class:`~graspview.perception.base.ReconstructionFailedError`) when no view has usable depth.
Cameras that cannot be used (missing or mis-shaped hints, a pose that is not rigid, intrinsics of
another image size: a principal point far from the image centre) raise :class:`MVSInputError`.

Why StereoSGBM on rectified pairs rather than this module's earlier plane sweep: on the real views
a plane sweep with numba semi-global aggregation over three neighbours took 3-5 s per view on the
project's shared 2-core machine against about 1 s for the same pairs through StereoSGBM, whose C++
aggregation also runs at a finer matching resolution. The geometric check is a numba kernel
(:mod:`graspview.perception._mvs_kernels`). ``graspview bench mvs-quality`` measures accuracy,
completeness and time on sim scenes and on folders of real posed views (``--data``).
"""

from __future__ import annotations

import enum
import hashlib
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import GraspViewError
from graspview.geometry.camera import check_intrinsics, scale_intrinsics
from graspview.geometry.se3 import check_pose, inv_pose
from graspview.perception.base import (
    InvalidImageError,
    Reconstruction,
    ReconstructionFailedError,
    ReconstructionHints,
    check_image,
)
from graspview.perception.pose_refinement import (
    PoseRefinement,
    PoseRefinementConfig,
    PoseRefiner,
)
from graspview.pointcloud.unproject import point_map

if TYPE_CHECKING:
    from graspview.perception._mvs_pairs import RectifiedPair

# StereoSGBM's aggregation modes by config name: 5 directions, 8 directions ("hh", full
# Hirschmueller), 4 directions, OpenCV's 3-way variant.
_SGBM_MODES = {
    "sgbm": "STEREO_SGBM_MODE_SGBM",
    "hh": "STEREO_SGBM_MODE_HH",
    "hh4": "STEREO_SGBM_MODE_HH4",
    "3way": "STEREO_SGBM_MODE_SGBM_3WAY",
}


class MVSStatus(str, enum.Enum):
    """Outcome of posed stereo for one view (and overall: the best of the views)."""

    OK = "ok"
    SINGLE_VIEW = "single_view"  # only one image: nothing to triangulate against
    NO_BASELINE = "no_baseline"  # every other camera is (nearly) where this one is
    NO_OVERLAP = "no_overlap"  # no other camera sees this view's pixels in the depth range
    LOW_TEXTURE = "low_texture"  # too few pixels have texture to match
    NO_CONFIDENT_DEPTH = "no_confident_depth"  # matching found (almost) no consistent depth


@dataclass(frozen=True)
class MVSConfig:
    """Parameters of posed multi-view stereo (distances in metres, sizes in pixels of the grid or,
    where said, of the matching resolution, grey levels 0-255); see the module docstring.

    grid_width: the output grid (depth, confidence, points) is this wide, aspect ratio kept;
    match_width: images are matched at this width (never upsampled; the finer, the more precise
    the sub-pixel disparity). depth_range_m: the z-range searched when the hints give none: 0.1 m
    (the gripper's fingertips) to 1.5 m (beyond the Gen3's 0.9 m reach, the table seen at a
    slant); ``sparse_range_margin`` widens the matched points' 2nd-98th percentile depths of a
    view (never beyond that range) to the range searched for it. max_neighbours /
    max_parallax_ratio: neighbours per view. min_parallax_px: the depth range must move pixels at
    least this much between two views (else "no baseline"). min_overlap: share of the reference
    image a neighbour must see. max_tilt_deg: pairs whose rectification would turn the camera
    more than this (a baseline along the line of sight) are not used; max_disparities: the widest
    disparity search (matching pixels). sgbm_block / sgbm_p1 / sgbm_p2 / sgbm_uniqueness /
    sgbm_speckle_px / sgbm_mode: StereoSGBM's block size, smoothness penalties per block
    pixel, uniqueness ratio (%), speckle window and aggregation (``hh``: 8 directions; ``sgbm``:
    5; ``hh4``: 4; ``3way``: OpenCV's fastest). window /
    min_texture_std: a pixel is textured when its window's standard deviation reaches this;
    max_fill_px: how far aggregation may carry depth from textured pixels. fill_support_px /
    fill_texture_window: a pixel without texture over ``fill_texture_window`` square keeps its
    depth only when, along a row, a column or a diagonal through it, the nearest textured pixels
    with depth on both sides (each within ``fill_support_px``) interpolate it within
    ``consistency_rel`` (0 turns the test off). static_zncc: a window
    that matches its neighbour's at the same pixel this well is fixed to the camera.
    consistency_px / consistency_rel: agreement between pairs and the forward-backward check's
    tolerances (reprojection in pixels, depth relative); min_confirmations: pairs or neighbour
    views that must agree with a depth. min_confident_fraction: share of a view's pixels that
    must be confident for status ``ok``. match_threads: views matched at once (StereoSGBM, which
    takes most of the time, runs one thread per call and releases the GIL; the output does not
    depend on it). refinement: the pose correction
    (``PoseRefinementConfig(enabled=False)`` trusts the given poses).

    The matching, fill and fusion settings were chosen on the ten real shelf views of
    ``shared/data/apc16-shelf-dev`` and checked on the simulated pairs of ``bench mvs-quality``;
    nothing was tuned on held-out data.
    """

    grid_width: int = 320
    match_width: int = 480
    depth_range_m: tuple[float, float] = (0.1, 1.5)
    sparse_range_margin: tuple[float, float] = (0.75, 1.3)
    max_neighbours: int = 3
    max_parallax_ratio: float = 2.5
    min_parallax_px: float = 4.0
    min_overlap: float = 0.15
    max_tilt_deg: float = 40.0
    max_disparities: int = 256
    sgbm_block: int = 5
    sgbm_p1: float = 8.0
    sgbm_p2: float = 96.0
    sgbm_uniqueness: int = 5
    sgbm_speckle_px: int = 100
    sgbm_mode: str = "hh"
    refine_window: int = 7
    normalise_sigma: float = 3.0
    verify_zncc: float = 0.5
    verify_window: int = 5
    verify_min_std: float = 3.0
    noise_std: float = 2.0
    window: int = 7
    min_texture_std: float = 1.0
    max_fill_px: int = 40
    fill_support_px: int = 80
    fill_texture_window: int = 3
    static_zncc: float = 0.9
    consistency_px: float = 1.0
    consistency_rel: float = 0.03
    min_confirmations: int = 2
    edge_jump_rel: float = 0.08
    edge_band_px: int = 1
    speckle_max_px: int = 40
    speckle_max_diff_rel: float = 0.02
    min_confident_fraction: float = 0.02
    match_threads: int = 2
    refinement: PoseRefinementConfig = field(default_factory=PoseRefinementConfig)

    def __post_init__(self) -> None:
        near, far = self.depth_range_m
        if not (np.isfinite(near) and np.isfinite(far) and 0.0 < near < far):
            raise ValueError(f"depth_range_m must be 0 < near < far, got {self.depth_range_m}")
        lo, hi = self.sparse_range_margin
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"sparse_range_margin must be 0 < lo <= 1 <= hi, got {lo, hi}")
        if self.grid_width < 16 or self.match_width < 16:
            raise ValueError(
                f"grid_width and match_width must be >= 16, got {self.grid_width}, "
                f"{self.match_width}"
            )
        if self.window < 3 or self.window % 2 == 0:
            raise ValueError(f"window must be odd and >= 3, got {self.window}")
        if self.sgbm_block < 1 or self.sgbm_block % 2 == 0:
            raise ValueError(f"sgbm_block must be odd, got {self.sgbm_block}")
        if not 0 <= self.sgbm_p1 < self.sgbm_p2:
            raise ValueError("need 0 <= sgbm_p1 < sgbm_p2")
        if self.sgbm_mode not in _SGBM_MODES:
            raise ValueError(
                f"sgbm_mode must be one of {sorted(_SGBM_MODES)}, got {self.sgbm_mode!r}"
            )
        if self.max_neighbours < 1 or self.max_parallax_ratio < 1.0:
            raise ValueError("need max_neighbours >= 1 and max_parallax_ratio >= 1")
        if self.max_disparities < 16 or not 0.0 < self.max_tilt_deg < 90.0:
            raise ValueError("need max_disparities >= 16 and 0 < max_tilt_deg < 90")
        if not 0.0 < self.static_zncc <= 1.0 or self.min_confirmations < 1:
            raise ValueError("need 0 < static_zncc <= 1 and min_confirmations >= 1")
        if self.max_fill_px < 0 or self.fill_support_px < 0:
            raise ValueError(
                f"max_fill_px and fill_support_px must be >= 0, got {self.max_fill_px}, "
                f"{self.fill_support_px}"
            )
        if self.fill_texture_window < 3 or self.fill_texture_window % 2 == 0:
            raise ValueError(
                f"fill_texture_window must be odd and >= 3, got {self.fill_texture_window}"
            )
        if self.match_threads < 1:
            raise ValueError(f"match_threads must be >= 1, got {self.match_threads}")


@dataclass(frozen=True)
class MVSViewReport:
    """What stereo did for one view: status, the neighbours it matched against, the widest
    disparity search (matching pixels), the share of pixels with texture and the share with
    confident depth, the depth range searched."""

    status: MVSStatus
    neighbours: tuple[int, ...]
    disparities: int
    textured_fraction: float
    confident_fraction: float
    detail: str = ""
    depth_range_m: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class MVSResult:
    """The reconstruction plus a per-view report and what pose refinement did; ``status`` is
    ``ok`` when any view is."""

    reconstruction: Reconstruction
    views: tuple[MVSViewReport, ...]
    wall_s: float
    refinement: PoseRefinement | None = None

    @property
    def status(self) -> MVSStatus:
        if any(v.status is MVSStatus.OK for v in self.views):
            return MVSStatus.OK
        return self.views[0].status

    @property
    def reason(self) -> str:
        return "; ".join(
            f"view {i}: {v.status.value}" + (f" ({v.detail})" if v.detail else "")
            for i, v in enumerate(self.views)
        )


class MVSInputError(GraspViewError, ValueError):
    """The cameras given to posed stereo cannot be used: missing or of the wrong shape, a pose
    that is not rigid, intrinsics that do not fit the images (the message names which)."""


#: A principal point farther than this share of the image size from its centre means intrinsics
#: of another image size (2x or 0.5x puts it at a corner or a quarter; real cameras: a few %).
MAX_PRINCIPAL_OFFSET = 0.2


class StereoFailedError(ReconstructionFailedError):
    """Posed stereo found no trustworthy depth in any view; ``result`` holds the reports."""

    def __init__(self, result: MVSResult) -> None:
        super().__init__(f"posed stereo (mvs) failed: {result.reason}", result.status.value)
        self.result = result


# ---------------------------------------------------------------------------------------- helpers


def grid_hw_for(input_hw: tuple[int, int], grid_width: int) -> tuple[int, int]:
    """The matching grid: ``grid_width`` wide (never upsampled), aspect ratio kept."""
    H, W = int(input_hw[0]), int(input_hw[1])
    if W <= grid_width:
        return H, W
    return max(2, round(H * grid_width / W)), int(grid_width)


def _grey(image: NDArray[np.uint8], grid_hw: tuple[int, int]) -> NDArray[np.float32]:
    import cv2

    grey = np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), dtype=np.float32)
    if grey.shape != grid_hw:
        size = (grid_hw[1], grid_hw[0])
        grey = np.asarray(cv2.resize(grey, size, interpolation=cv2.INTER_AREA), dtype=np.float32)
    return grey


def _weak_texture(grey: NDArray[np.float32], window: int, std: float) -> NDArray[np.bool_]:
    """Pixels whose ``window``-square grey-level standard deviation is below ``std``."""
    mean = _box(grey, window)
    var = np.maximum(_box(grey * grey, window) - mean * mean, 0.0)
    return np.asarray(var < std * std)


def _box(image: NDArray[Any], window: int) -> NDArray[np.float32]:
    import cv2

    box = cv2.boxFilter(
        image, cv2.CV_32F, (window, window), normalize=True, borderType=cv2.BORDER_REFLECT
    )
    return np.asarray(box, dtype=np.float32)


def plane_homography(
    K_ref: NDArray[np.float64],
    K_nb: NDArray[np.float64],
    T_nb_ref: NDArray[np.float64],
    inverse_depth: float,
) -> NDArray[np.float64]:
    """Pixels of the reference view -> pixels of the neighbour, for the plane ``z_ref = 1 / w``.

    A point ``X`` on the plane satisfies ``w e_z . X = 1``, so ``T_nb_ref X = (R + w t e_z^T) X``;
    with ``X = z K_ref^-1 x`` the homography is ``K_nb (R + w t e_z^T) K_ref^-1`` (up to scale).
    ``w = 0`` is the plane at infinity (pure rotation).
    """
    R = T_nb_ref[:3, :3]
    t = T_nb_ref[:3, 3]
    M = R.copy()
    M[:, 2] += t * inverse_depth
    return K_nb @ M @ np.linalg.inv(K_ref)


def _sample_pixels(grid_hw: tuple[int, int], n: int = 12) -> NDArray[np.float64]:
    H, W = grid_hw
    u, v = np.meshgrid(np.linspace(0, W - 1, n), np.linspace(0, H - 1, n))
    return np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=0)


def _project_plane(H: NDArray[np.float64], pix: NDArray[np.float64]) -> NDArray[np.float64]:
    q = H @ pix
    with np.errstate(divide="ignore", invalid="ignore"):
        return q[:2] / q[2]


def pair_geometry(
    K_ref: NDArray[np.float64],
    K_nb: NDArray[np.float64],
    T_nb_ref: NDArray[np.float64],
    grid_hw: tuple[int, int],
    depth_range: tuple[float, float],
) -> tuple[float, float]:
    """``(parallax_px, overlap)`` of a reference/neighbour pair on a 12x12 grid of pixels.

    parallax_px: the largest image motion, over the sampled pixels, between the near and the far
    plane (how many pixels the depth range spans: 0 for identical cameras). overlap: the largest
    share, over near / middle / far planes, of sampled pixels landing inside the neighbour image
    and in front of it.
    """
    near, far = depth_range
    pix = _sample_pixels(grid_hw)
    H, W = grid_hw
    Kinv = np.linalg.inv(K_ref)
    rays = Kinv @ pix
    overlap = 0.0
    projections = []
    for z in (near, 2.0 / (1.0 / near + 1.0 / far), far):
        X_nb = T_nb_ref[:3, :3] @ (rays * z) + T_nb_ref[:3, 3:4]
        uv = _project_plane(plane_homography(K_ref, K_nb, T_nb_ref, 1.0 / z), pix)
        projections.append(uv)
        inside = (
            (X_nb[2] > 1e-6) & (uv[0] >= 0) & (uv[0] <= W - 1) & (uv[1] >= 0) & (uv[1] <= H - 1)
        )
        overlap = max(overlap, float(inside.mean()))
    motion = np.linalg.norm(projections[0] - projections[2], axis=0)
    motion = motion[np.isfinite(motion)]
    parallax = float(motion.max()) if motion.size else 0.0
    return parallax, overlap


# ------------------------------------------------------------------------------ stereo's steps


@dataclass(frozen=True)
class _Frames:
    """The images as stereo sees them: sizes (input, output grid, matching), grey images at the
    grid and at the matching resolution, and the grid's pixel centres in matching pixels."""

    input_hw: tuple[int, int]
    grid_hw: tuple[int, int]
    match_hw: tuple[int, int]
    grey: list[NDArray[np.float32]]
    grey_match: list[NDArray[np.float32]]
    grid_uv: tuple[NDArray[np.float32], NDArray[np.float32]]


@dataclass(frozen=True)
class _Cameras:
    """The cameras stereo matches with: intrinsics at the grid and the matching resolution, the
    poses (corrected when refinement applied), and every pair's parallax and overlap."""

    K: NDArray[np.float64]
    K_match: NDArray[np.float64]
    T_base_cam: NDArray[np.float64]
    T_cam_base: NDArray[np.float64]
    parallax: NDArray[np.float64]
    overlap: NDArray[np.float64]
    refinement: PoseRefinement | None


@dataclass(frozen=True)
class _ViewMatch:
    """One view's pair depths (one per chosen neighbour), the widest disparity search, the depth
    range searched, its textured pixels, and why it failed before fusion (``None``: it did not)."""

    estimates: list[NDArray[np.float32]]
    neighbours: tuple[int, ...]
    disparities: int
    depth_range: tuple[float, float]
    textured: NDArray[np.bool_]
    failure: tuple[MVSStatus, str] | None


def _model_frame(
    depth: NDArray[np.float32],
    confidence: NDArray[np.float32],
    cameras: _Cameras,
    frames: _Frames,
) -> Reconstruction:
    """The reconstruction in the first camera's frame (metres): poses, points and depth."""
    S = len(depth)
    T_cam_model = cameras.T_cam_base @ cameras.T_base_cam[0]  # model = first camera: T_cams_cam0
    T_cam_model[0] = np.eye(4)
    points = np.zeros((S, *frames.grid_hw, 3), dtype=np.float32)
    for s in range(S):
        pts_cam = point_map(depth[s], cameras.K[s])  # NaN where no depth
        T_model_cam = inv_pose(T_cam_model[s])
        points[s] = np.where(
            depth[s][..., None] > 0, pts_cam @ T_model_cam[:3, :3].T + T_model_cam[:3, 3], 0.0
        )
    return Reconstruction(
        depth=depth,
        confidence=confidence,
        points_model=points,
        T_cam_model=T_cam_model,
        K=cameras.K,
        grid_hw=frames.grid_hw,
        input_hw=frames.input_hw,
        is_metric=True,
        source="mvs",
    ).validate()


# ---------------------------------------------------------------------------------------- backend


class MVSGeometry:
    """The ``mvs`` Reconstructor: posed multi-view stereo (needs ``hints.K`` and
    ``hints.T_base_cam`` for every image; two or more images). Deterministic, no weights."""

    name = "mvs"
    # The pipeline reads this: one image gives nothing to triangulate, so the initial view is
    # captured as a stereo pair (PerceptionConfig.stereo_baseline_m).
    requires_baseline = True

    def __init__(self, config: MVSConfig | None = None, *, cache_size: int = 32) -> None:
        self.config = config if config is not None else MVSConfig()
        # An episode reconstructs the growing set of views again after every NBV; a pair whose
        # images, poses and depth range are unchanged gives the same depth, so it is kept (keyed
        # by a digest of exactly those inputs) instead of matched again.
        self.cache_size = int(cache_size)
        self._cache: OrderedDict[bytes, NDArray[np.float32]] = OrderedDict()
        self._cache_lock = threading.Lock()  # views are matched in threads (match_threads)
        self._refiner = PoseRefiner(self.config.refinement)

    def reconstruct(
        self, images: Sequence[NDArray[np.uint8]], hints: ReconstructionHints | None = None
    ) -> Reconstruction:
        """Metric geometry of ``images``; raises :class:`StereoFailedError` when no view has
        trustworthy depth (the exception carries the per-view reports)."""
        result = self.stereo(images, hints)
        if result.status is not MVSStatus.OK:
            raise StereoFailedError(result)
        return result.reconstruction

    # ------------------------------------------------------------------------------------------
    def _check_inputs(
        self, images: Sequence[NDArray[np.uint8]], hints: ReconstructionHints | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[float, float]]:
        if len(images) == 0:
            raise InvalidImageError("mvs geometry needs at least one image")
        for i, image in enumerate(images):
            check_image(image, f"images[{i}]")
        hw = images[0].shape[:2]
        for i, image in enumerate(images):
            if image.shape[:2] != hw:
                raise InvalidImageError(f"images[{i}] is {image.shape[:2]}, images[0] is {hw}")
        if hints is None or hints.K is None or hints.T_base_cam is None:
            raise MVSInputError(
                "the 'mvs' geometry backend needs the camera of every image: "
                "ReconstructionHints with K (S, 3, 3) and T_base_cam (S, 4, 4)"
            )
        S = len(images)
        K = np.asarray(hints.K, dtype=np.float64)
        T = np.asarray(hints.T_base_cam, dtype=np.float64)
        if K.shape != (S, 3, 3) or T.shape != (S, 4, 4):
            raise MVSInputError(
                f"hints must cover all {S} images: got K {K.shape}, T_base_cam {T.shape}"
            )
        try:
            for i in range(S):
                check_intrinsics(K[i], f"hints.K[{i}]")
            check_pose(T, "hints.T_base_cam", batch=True)
        except ValueError as exc:
            raise MVSInputError(str(exc)) from exc
        _check_principal_points(K, hw)
        depth_range = self.config.depth_range_m
        if hints.depth_range_m is not None:
            near, far = (float(x) for x in hints.depth_range_m)
            if not (np.isfinite(near) and np.isfinite(far) and 0.0 < near < far):
                raise MVSInputError(
                    f"hints.depth_range_m must be 0 < near < far, got {(near, far)}"
                )
            depth_range = (near, far)
        return K, T, depth_range

    def _pairs(
        self,
        K: NDArray[np.float64],
        T_base_cam: NDArray[np.float64],
        grid_hw: tuple[int, int],
        depth_range: tuple[float, float],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(S, S) parallax (grid px) and overlap of every ordered pair (reference, neighbour)."""
        S = len(K)
        T_cam_base = inv_pose(T_base_cam)
        parallax = np.zeros((S, S))
        overlap = np.zeros((S, S))
        for r in range(S):
            for n in range(S):
                if n != r:
                    parallax[r, n], overlap[r, n] = pair_geometry(
                        K[r], K[n], T_cam_base[n] @ T_base_cam[r], grid_hw, depth_range
                    )
        return parallax, overlap

    def _view_range(
        self, refinement: PoseRefinement | None, r: int, depth_range: tuple[float, float]
    ) -> tuple[float, float]:
        """The depth range searched for view ``r``: the matched points' range widened by
        ``sparse_range_margin``, inside the configured (or hinted) range."""
        if refinement is None or not refinement.depth_range_m[r, 0] > 0:
            return depth_range
        lo, hi = self.config.sparse_range_margin
        near = max(depth_range[0], lo * float(refinement.depth_range_m[r, 0]))
        far = min(depth_range[1], hi * float(refinement.depth_range_m[r, 1]))
        return (near, far) if far > 1.2 * near else depth_range

    def _pair_key(self, *arrays: NDArray[Any], extra: object) -> bytes:
        digest = hashlib.sha1(repr((self.config, extra)).encode())
        for a in arrays:
            digest.update(np.ascontiguousarray(a).data)
        return digest.digest()

    def stereo(
        self, images: Sequence[NDArray[np.uint8]], hints: ReconstructionHints | None = None
    ) -> MVSResult:
        """Depth, confidence and points of every view, with a status per view (never raises for
        bad geometry: a failed view has zero confidence and says why)."""
        t0 = time.perf_counter()
        K_in, T_given, depth_range = self._check_inputs(images, hints)
        frames = self._frames(images)
        cameras = self._cameras(images, frames, K_in, T_given, depth_range)
        views = self._match_views(frames, cameras, depth_range)
        depth, support = self._fuse_views(views, frames.grid_hw)
        depth, confidence = self._confirm(depth, support, views, cameras, frames.grey)
        reports = self._reports(views, confidence)
        reconstruction = _model_frame(depth, confidence, cameras, frames)
        return MVSResult(reconstruction, reports, time.perf_counter() - t0, cameras.refinement)

    def _frames(self, images: Sequence[NDArray[np.uint8]]) -> _Frames:
        """Grey images at the output grid and at the matching resolution (locally normalised)."""
        from graspview.perception._mvs_pairs import local_normalise

        cfg = self.config
        input_hw = (int(images[0].shape[0]), int(images[0].shape[1]))
        grid_hw = grid_hw_for(input_hw, cfg.grid_width)
        match_hw = grid_hw_for(input_hw, max(cfg.match_width, grid_hw[1]))
        grey = [_grey(np.asarray(im), grid_hw) for im in images]
        grey_match = [_grey(np.asarray(im), match_hw) for im in images]
        if cfg.normalise_sigma > 0:
            grey_match = [
                local_normalise(g, cfg.normalise_sigma, cfg.noise_std) for g in grey_match
            ]
        # Output grid pixel centres in matching-resolution pixels.
        sy, sx = match_hw[0] / grid_hw[0], match_hw[1] / grid_hw[1]
        gu, gv = np.meshgrid((np.arange(grid_hw[1]) + 0.5) * sx - 0.5,
                             (np.arange(grid_hw[0]) + 0.5) * sy - 0.5)  # fmt: skip
        grid_uv = (gu.astype(np.float32), gv.astype(np.float32))
        return _Frames(input_hw, grid_hw, match_hw, grey, grey_match, grid_uv)

    def _cameras(
        self,
        images: Sequence[NDArray[np.uint8]],
        frames: _Frames,
        K_in: NDArray[np.float64],
        T_given: NDArray[np.float64],
        depth_range: tuple[float, float],
    ) -> _Cameras:
        """The usable pairs of views, the poses corrected from their matches, and the cameras at
        the grid and the matching resolution."""
        cfg = self.config
        S = len(images)
        input_hw, grid_hw = frames.input_hw, frames.grid_hw
        K = np.stack([scale_intrinsics(K_in[s], input_hw, grid_hw) for s in range(S)])
        parallax, overlap = self._pairs(K, T_given, grid_hw, depth_range)
        usable = (parallax >= cfg.min_parallax_px) & (overlap >= cfg.min_overlap)
        pairs = [(a, b) for a in range(S) for b in range(a + 1, S) if usable[a, b] or usable[b, a]]
        refinement = None
        T_base_cam = T_given
        if pairs and cfg.refinement.enabled:
            refinement = self._refiner.refine(
                [np.asarray(im) for im in images], K_in, T_given, pairs, depth_range
            )
            T_base_cam = refinement.T_base_cam
            K_in = refinement.K
            K = np.stack([scale_intrinsics(K_in[s], input_hw, grid_hw) for s in range(S)])
        K_match = np.stack([scale_intrinsics(K_in[s], input_hw, frames.match_hw) for s in range(S)])
        return _Cameras(K, K_match, T_base_cam, inv_pose(T_base_cam), parallax, overlap, refinement)

    def _match_views(
        self, frames: _Frames, cameras: _Cameras, depth_range: tuple[float, float]
    ) -> list[_ViewMatch]:
        """Every view's pair depths, ``match_threads`` views at a time (each view's work is
        independent of the others', so the order does not change the result)."""
        S = len(frames.grey)
        threads = min(self.config.match_threads, S)
        if threads <= 1:
            return [self._match_view(r, frames, cameras, depth_range) for r in range(S)]
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=threads) as pool:
            return list(
                pool.map(lambda r: self._match_view(r, frames, cameras, depth_range), range(S))
            )

    def _match_view(
        self, r: int, frames: _Frames, cameras: _Cameras, depth_range: tuple[float, float]
    ) -> _ViewMatch:
        """Depth estimates of view ``r`` from each neighbour it can be rectified with, or why
        it has none."""
        from graspview.perception._mvs_pairs import rectify_pair

        cfg = self.config
        grey, match_hw = frames.grey, frames.match_hw
        view_range = self._view_range(cameras.refinement, r, depth_range)
        candidates, failure = self._neighbours(r, cameras.parallax, cameras.overlap)
        mean_r = _box(grey[r], cfg.window)
        var_r = np.maximum(_box(grey[r] * grey[r], cfg.window) - mean_r * mean_r, 0.0)
        textured = var_r >= cfg.min_texture_std**2
        estimates: list[NDArray[np.float32]] = []
        if failure is None and float(textured.mean()) < cfg.min_confident_fraction:
            failure = (
                MVSStatus.LOW_TEXTURE,
                f"{100 * float(textured.mean()):.1f}% of pixels have texture (grey-level "
                f"std >= {cfg.min_texture_std:g} over {cfg.window}x{cfg.window})",
            )
        chosen: list[int] = []
        searched = 0
        refused: list[str] = []
        static = np.zeros(frames.grid_hw, dtype=np.int32)
        for n in candidates if failure is None else ():
            if len(chosen) == cfg.max_neighbours:
                break
            T_n_r = cameras.T_cam_base[n] @ cameras.T_base_cam[r]
            pair, why = rectify_pair(
                cameras.K_match[r], cameras.K_match[n], T_n_r, (match_hw[1], match_hw[0]),
                view_range, max_tilt_deg=cfg.max_tilt_deg, max_disparities=cfg.max_disparities,
            )  # fmt: skip
            if pair is None:
                refused.append(f"view {n}: {why}")
                continue
            chosen.append(n)
            searched = max(searched, pair.num_disparities)
            static += _static(grey[r], grey[n], mean_r, var_r, cfg)
            # A copy: the cache keeps the pair's own depth, and the masks below write into this.
            z = self._pair_depth(r, n, pair, T_n_r, view_range, frames, cameras).copy()
            if cfg.verify_zncc > 0:
                K = cameras.K
                z[_mismatched(grey[r], grey[n], z, K[r], K[n], T_n_r, mean_r, var_r, cfg)] = 0
            estimates.append(z)
        if failure is None and not chosen:
            failure = (MVSStatus.NO_OVERLAP, "no pair can be rectified: " + "; ".join(refused))
        if chosen:
            # Content that matches at the same pixel in every neighbour rides with the camera.
            riding = static >= len(chosen)
            for z in estimates:
                z[riding] = 0.0
        return _ViewMatch(estimates, tuple(chosen), searched, view_range, textured, failure)

    def _pair_depth(
        self,
        r: int,
        n: int,
        pair: RectifiedPair,
        T_n_r: NDArray[np.float64],
        view_range: tuple[float, float],
        frames: _Frames,
        cameras: _Cameras,
    ) -> NDArray[np.float32]:
        """Depth of view ``r`` matched against neighbour ``n`` on the grid, from the cache when
        the pair's inputs are unchanged."""
        import cv2

        from graspview.perception._mvs_pairs import pair_depth

        cfg = self.config
        grey_match, K_match = frames.grey_match, cameras.K_match
        key = self._pair_key(
            grey_match[r], grey_match[n], K_match[r], K_match[n], T_n_r,
            extra=(view_range, frames.grid_hw),
        )  # fmt: skip
        with self._cache_lock:
            z = self._cache.get(key)
            if z is not None:
                self._cache.move_to_end(key)
        if z is None:
            z = pair_depth(
                grey_match[r], grey_match[n], pair, frames.grid_uv,
                block=cfg.sgbm_block, p1=cfg.sgbm_p1, p2=cfg.sgbm_p2,
                uniqueness=cfg.sgbm_uniqueness, speckle_px=cfg.sgbm_speckle_px,
                mode=getattr(cv2, _SGBM_MODES[cfg.sgbm_mode]),
                refine_window=cfg.refine_window,
                normalised=cfg.normalise_sigma > 0,
            )  # fmt: skip
            with self._cache_lock:
                self._cache[key] = z
                while len(self._cache) > self.cache_size:
                    self._cache.popitem(last=False)
        return z

    def _fuse_views(
        self, views: Sequence[_ViewMatch], grid_hw: tuple[int, int]
    ) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """Each view's depth fused from its pairs, and how many pairs agree with it."""
        S = len(views)
        depth = np.zeros((S, *grid_hw), dtype=np.float32)
        support = np.zeros((S, *grid_hw), dtype=np.int32)
        for r, view in enumerate(views):
            if view.failure is not None or not view.estimates:
                continue
            depth[r], support[r] = self._fuse_pairs(view)
        return depth, support

    def _fuse_pairs(self, view: _ViewMatch) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """One view's pairs fused: estimates within consistency_rel of their median agree."""
        import cv2

        cfg = self.config
        Z = np.stack(view.estimates)
        valid = Z > 0
        # Median of the valid estimates (invalid ones sorted to the end as +inf).
        count = valid.sum(axis=0)
        ranked = np.sort(np.where(valid, Z, np.inf), axis=0)
        lo = np.take_along_axis(ranked, np.maximum(count - 1, 0)[None] // 2, axis=0)[0]
        hi = np.take_along_axis(ranked, (count // 2)[None], axis=0)[0]
        med = np.where(count > 0, 0.5 * (lo + hi), 0.0)
        agree = valid & (np.abs(Z - med) <= cfg.consistency_rel * med)
        n_agree = agree.sum(axis=0)
        fused = np.where(n_agree > 0, (Z * agree).sum(axis=0) / np.maximum(n_agree, 1), 0.0)
        # Two pairs that disagree with no third to decide: neither is trusted.
        split = (valid.sum(axis=0) >= 2) & (n_agree < 2)
        fused[split] = 0.0
        n_agree[split] = 0
        if cfg.max_fill_px > 0:
            # Too far from any texture for aggregation to be constrained by it.
            flat = np.ascontiguousarray((~view.textured).astype(np.uint8))
            far = cv2.distanceTransform(flat, cv2.DIST_L2, 3) > cfg.max_fill_px
            fused[far] = 0.0
            n_agree[far] = 0
        return fused, n_agree

    def _confirm(
        self,
        depth: NDArray[np.float32],
        support: NDArray[np.int32],
        views: Sequence[_ViewMatch],
        cameras: _Cameras,
        grey: Sequence[NDArray[np.float32]],
    ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Depth and confidence that pass the forward-backward geometric check against every
        neighbour with depth, less one-sided fills, edge bands and speckles."""
        from graspview.perception import _mvs_kernels as kernels

        cfg = self.config
        S = len(views)
        K, T_base_cam, T_cam_base = cameras.K, cameras.T_base_cam, cameras.T_cam_base
        for r in range(S):
            if views[r].failure is not None:
                continue
            for n in views[r].neighbours:
                if views[n].failure is not None:
                    continue
                support[r] += kernels.consistency(
                    depth[r], depth[n], K[r], K[n], T_cam_base[n] @ T_base_cam[r],
                    float(cfg.consistency_px), float(cfg.consistency_rel),
                )  # fmt: skip
        confirmed = (depth > 0) & (support >= cfg.min_confirmations)
        confidence = np.where(
            confirmed, np.minimum(1.0, support / (cfg.min_confirmations + 1.0)), 0.0
        ).astype(np.float32)
        if cfg.edge_band_px > 0:
            for r in range(S):
                band = _edge_band(depth[r], confidence[r] > 0, cfg.edge_jump_rel, cfg.edge_band_px)
                confidence[r][band] = 0.0
        if cfg.fill_support_px > 0:
            for r in range(S):
                if views[r].failure is None:
                    confidence[r][self._one_sided_fill(depth[r], confidence[r] > 0, grey[r])] = 0
        if cfg.speckle_max_px > 0:
            for r in range(S):
                speckles = _speckles(depth[r], confidence[r] > 0, cfg.speckle_max_px,
                                     cfg.speckle_max_diff_rel)  # fmt: skip
                confidence[r][speckles] = 0.0
        depth = np.where(confidence > 0, depth, 0.0).astype(np.float32)
        return depth, confidence

    def _one_sided_fill(
        self, depth: NDArray[np.float32], valid: NDArray[np.bool_], grey: NDArray[np.float32]
    ) -> NDArray[np.bool_]:
        """Valid pixels without texture whose depth no two textured pixels across them support.

        Aggregation carries depth into a flat region from its textured edges. Where the region
        lies between textured pixels of one surface (a box's plain face between its edges and
        print), the depth they give, interpolated across, is the region's; where it has texture on
        one side only (the empty, uniform background beside an object, seen in both views alike,
        so the geometric check keeps it), the fill is that side's depth carried into nothing: a
        phantom surface floating beside the object, where a gripper's fingers must pass. The test
        uses a small window (``fill_texture_window``), since a window straddling the object's
        silhouette would count the background beside it as textured."""
        from graspview.perception import _mvs_kernels as kernels

        cfg = self.config
        textured = ~_weak_texture(grey, cfg.fill_texture_window, cfg.min_texture_std)
        supported = kernels.fill_supported(
            np.where(valid, depth, 0.0).astype(np.float32), np.ascontiguousarray(textured),
            int(cfg.fill_support_px), float(cfg.consistency_rel),
        )  # fmt: skip
        return np.asarray(valid & ~textured & ~supported)

    def _reports(
        self, views: Sequence[_ViewMatch], confidence: NDArray[np.float32]
    ) -> tuple[MVSViewReport, ...]:
        """The status of every view: its early failure, too little confident depth, or ok."""
        cfg = self.config
        reports = []
        for r, view in enumerate(views):
            frac = float((confidence[r] > 0).mean())
            failed = view.failure
            if failed is not None:
                status, detail = failed
            elif frac < cfg.min_confident_fraction:
                status = MVSStatus.NO_CONFIDENT_DEPTH
                detail = (
                    f"{100 * frac:.1f}% of pixels passed matching and the geometric check "
                    f"(needs {100 * cfg.min_confident_fraction:.0f}%)"
                )
            else:
                status, detail = MVSStatus.OK, ""
            reports.append(
                MVSViewReport(
                    status,
                    view.neighbours,
                    view.disparities,
                    float(view.textured.mean()),
                    frac,
                    detail,
                    view.depth_range,
                )
            )
        return tuple(reports)

    def _neighbours(
        self, r: int, parallax: NDArray[np.float64], overlap: NDArray[np.float64]
    ) -> tuple[list[int], tuple[MVSStatus, str] | None]:
        """Candidate neighbours of view ``r`` (smallest usable parallax first, at most
        ``max_parallax_ratio`` times it), and a failure status when there is none."""
        cfg = self.config
        S = len(parallax)
        if S < 2:
            return [], (MVSStatus.SINGLE_VIEW, "one image: nothing to triangulate against")
        others = [n for n in range(S) if n != r]
        enough = [n for n in others if parallax[r, n] >= cfg.min_parallax_px]
        usable = sorted((parallax[r, n], n) for n in enough if overlap[r, n] >= cfg.min_overlap)
        if not usable:
            if not enough:
                best = max(parallax[r, n] for n in others)
                return [], (
                    MVSStatus.NO_BASELINE,
                    f"the depth range moves pixels by at most {best:.2f} px between views "
                    f"(needs {cfg.min_parallax_px:g} px)",
                )
            best = max(overlap[r, n] for n in enough)
            return [], (
                MVSStatus.NO_OVERLAP,
                f"other views see at most {100 * best:.0f}% of this view "
                f"(needs {100 * cfg.min_overlap:.0f}%)",
            )
        closest = usable[0][0]
        return [n for p, n in usable if p <= cfg.max_parallax_ratio * closest], None


def _check_principal_points(K: NDArray[np.float64], hw: tuple[int, ...]) -> None:
    """:class:`MVSInputError` when a principal point lies far from the image centre: intrinsics
    of another image size (calibrated at another resolution, or the image resized)."""
    H, W = int(hw[0]), int(hw[1])
    for i, Ki in enumerate(K):
        off_x = abs(Ki[0, 2] - 0.5 * (W - 1)) / W
        off_y = abs(Ki[1, 2] - 0.5 * (H - 1)) / H
        if max(off_x, off_y) > MAX_PRINCIPAL_OFFSET:
            raise MVSInputError(
                f"hints.K[{i}] puts the principal point at ({Ki[0, 2]:.1f}, {Ki[1, 2]:.1f}) px, "
                f"far from the centre of the {W}x{H} images: intrinsics of another image size?"
            )


def _mismatched(
    grey_r: NDArray[np.float32],
    grey_n: NDArray[np.float32],
    z: NDArray[np.float32],
    K_r: NDArray[np.float64],
    K_n: NDArray[np.float64],
    T_n_r: NDArray[np.float64],
    mean_r: NDArray[np.float32],
    var_r: NDArray[np.float32],
    cfg: MVSConfig,
) -> NDArray[np.bool_]:
    """Textured pixels whose window does not match the neighbour at the depth found (ZNCC below
    ``verify_zncc`` with the neighbour resampled through each pixel's own depth).

    Aggregation spreads an object's depth a few pixels over the background beside it (the
    window straddles the edge and the textured side wins): those background pixels float in
    front of the background, in every view alike, so the geometric check keeps them; their own
    texture, seen at that depth from the neighbour, does not match."""
    import cv2

    H, W = z.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    Kinv = np.linalg.inv(K_r)
    rays = np.stack([Kinv[0, 0] * u + Kinv[0, 1] * v + Kinv[0, 2], Kinv[1, 1] * v + Kinv[1, 2],
                     np.ones_like(u)], axis=-1)  # fmt: skip
    X = rays * z[..., None] @ T_n_r[:3, :3].T + T_n_r[:3, 3]
    q = X @ K_n.T
    with np.errstate(divide="ignore", invalid="ignore"):
        mx = np.where(q[..., 2] > 1e-6, q[..., 0] / q[..., 2], -1.0).astype(np.float32)
        my = np.where(q[..., 2] > 1e-6, q[..., 1] / q[..., 2], -1.0).astype(np.float32)
    warped = cv2.remap(grey_n, mx, my, cv2.INTER_LINEAR, borderValue=0.0)
    win = cfg.verify_window
    mean_w = _box(warped, win)
    var_w = np.maximum(_box(warped * warped, win) - mean_w * mean_w, 0.0)
    mean_c = _box(grey_r, win)
    var_c = np.maximum(_box(grey_r * grey_r, win) - mean_c * mean_c, 0.0)
    cov = _box(warped * grey_r, win) - mean_w * mean_c
    zncc = cov / np.sqrt(var_c * var_w + 1e-6)
    textured = var_c >= cfg.verify_min_std**2
    return (z > 0) & textured & (zncc < cfg.verify_zncc)


def _static(
    grey_r: NDArray[np.float32],
    grey_n: NDArray[np.float32],
    mean_r: NDArray[np.float32],
    var_r: NDArray[np.float32],
    cfg: MVSConfig,
) -> NDArray[np.int32]:
    """1 where a textured window of the reference matches the neighbour's window at the same
    pixel (ZNCC >= ``static_zncc``): content fixed to the camera, like the gripper's fingers."""
    mean_n = _box(grey_n, cfg.window)
    var_n = np.maximum(_box(grey_n * grey_n, cfg.window) - mean_n * mean_n, 0.0)
    cov = _box(grey_r * grey_n, cfg.window) - mean_r * mean_n
    textured = (var_r >= 9.0 * cfg.min_texture_std**2) & (var_n >= 9.0 * cfg.min_texture_std**2)
    zncc = cov / np.sqrt(np.maximum(var_r * var_n, 1e-6))
    return (textured & (zncc >= cfg.static_zncc)).astype(np.int32)


def _edge_band(
    depth: NDArray[np.float32], valid: NDArray[np.bool_], jump_rel: float, band_px: int
) -> NDArray[np.bool_]:
    """Near-side pixels within ``band_px`` of a depth jump of more than ``jump_rel`` between two
    valid 4-neighbours. A window there spans two surfaces and the textured one wins, so the near
    surface "fattens" into the far one by up to half a window: pixels of the far surface take the
    near depth and float in front of it (they block a gripper's fingers). Pixels of the band whose
    depth is that of the far side (within ``jump_rel`` of the local maximum) are kept, so a target
    seen between occluders keeps its pixels next to their edges."""
    import cv2

    z = depth.astype(np.float64)
    jumps = np.zeros(depth.shape, dtype=bool)
    for axis in (0, 1):
        a = np.moveaxis(z, axis, 0)
        va = np.moveaxis(valid, axis, 0)
        both = va[1:] & va[:-1]
        jump = both & (np.abs(a[1:] - a[:-1]) > jump_rel * np.minimum(a[1:], a[:-1]))
        marks = np.moveaxis(jumps, axis, 0)
        marks[1:] |= jump
        marks[:-1] |= jump
    if not jumps.any():
        return jumps
    kernel = np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8)
    band = np.asarray(cv2.dilate(jumps.astype(np.uint8), kernel) > 0)
    local_far = cv2.dilate(np.where(valid, depth, 0.0).astype(np.float32), kernel)
    far_side = depth >= (1.0 - jump_rel) * local_far
    return band & valid & ~far_side


_LOG_DEPTH_UNITS = 2000.0  # int16 log-depth steps per e-fold: 0.05% resolution, 0.1 m..50 m
_NO_DEPTH = -32768


def _speckles(
    depth: NDArray[np.float32], valid: NDArray[np.bool_], max_px: int, max_diff_rel: float
) -> NDArray[np.bool_]:
    """Valid pixels in connected patches of at most ``max_px`` pixels, where 4-neighbours join a
    patch when their depths differ by at most ``max_diff_rel`` (relative). Mismatches on
    repetitive texture (a checkered table seen from a wide baseline) pass the geometric check
    when the pattern repeats in both directions, but come as isolated specks; true surfaces come
    as large patches. OpenCV's ``filterSpeckles`` on log depth does exactly this labelling."""
    import cv2

    if not valid.any():
        return np.zeros(depth.shape, dtype=bool)
    log_depth = np.full(depth.shape, _NO_DEPTH, dtype=np.int16)
    z = np.clip(depth[valid].astype(np.float64), 0.1, 50.0)
    log_depth[valid] = np.round(np.log(z / 0.1) * _LOG_DEPTH_UNITS).astype(np.int16)
    filtered = log_depth.copy()
    max_diff = max(1, round(max_diff_rel * _LOG_DEPTH_UNITS))
    cv2.filterSpeckles(filtered, _NO_DEPTH, int(max_px), int(max_diff))
    return valid & (filtered == _NO_DEPTH)


def make_mvs_geometry(config: MVSConfig | None = None, **overrides: object) -> MVSGeometry:
    """Registry factory of the ``mvs`` backend; keyword overrides set :class:`MVSConfig` fields
    (e.g. ``grid_width=480``)."""
    from dataclasses import replace

    base = config if config is not None else MVSConfig()
    return MVSGeometry(replace(base, **overrides) if overrides else base)  # type: ignore[arg-type]

"""Correcting robot camera poses from image matches before posed stereo.

Posed stereo needs the relative pose of two views to a fraction of a pixel; a robot's camera poses
(kinematics times a hand-eye calibration) are good to millimetres and a fraction of a degree, and
a rotation error of 0.5 deg already moves pixels by ~5 px at f = 600 px. On the real shelf views
(``shared/data/apc16-shelf-dev``) the given poses put SIFT matches 3-11 px off their predicted
positions (1-9 px across the epipolar lines), so no window along the epipolar line matched and
stereo came out nearly empty. This module fixes the poses, keeping the robot's metric scale:

1. SIFT features per view (OpenCV), matched between the pairs the caller names (ratio test, one
   match per feature); a match must lie within ``prior_px`` of the robot's epipolar segment over
   the depth range (the poses are roughly right) and must move by more than ``min_motion_px``
   (content fixed to the camera, such as the gripper in a wrist view, matches at the same pixel
   in every view and is not the scene); RANSAC on the essential matrix keeps the rest.
2. Matches chain into tracks (union-find); a track seen twice in one view is dropped.
3. Points are triangulated with the robot's poses. When those already explain the tracks
   (median reprojection error <= ``accept_px``) they are kept exactly: simulated poses are exact
   and nothing should move them.
4. Otherwise a bundle adjustment (:func:`graspview.geometry.bundle.bundle_adjust`) moves every
   camera but one per group of views the tracks connect, under a hand-eye error model of the
   robot poses (:func:`_hand_eye_prior`: one shared camera-frame correction, loose, plus a small
   one per view); then the relative translations are scaled so that the kinematic fit of
   :func:`graspview.geometry.motion_scale.fit_scale` gives exactly lambda = 1: the metric scale
   stays the robot's, as in the paper's online alignment. The focal length is refined too, held
   to the calibration's accuracy (``sigma_focal``, 1 %).

Why this prior (measured on the shelf views against the sensor, the sparse points' depth at the
features): how deep the scene is couples to a rotation about the axis across each baseline, which
the images pin down only from second-order effects (which unmodelled lens distortion biases), and
a free focal length trades against it. Corrected per view with loose priors (2 deg, 1 cm, focal
length 3 %), 3-5 view subsets of the ten views came out a median 2.3-4.6 % off in depth scale
(against the sensor moved by its registration offset; every subset of 3, 4 and 5 views); the
refined focal length ranged -2.7 to +6.1 % between subsets of one camera. The corrections of all
ten views are one 4.2 deg hand-eye rotation to within 0.3 deg per view: held to that model, with
each group of connected views anchored and the focal length held to 1 %, the subsets come out a
median
0.7-2.4 % off (before 2.3-4.6 %) and at most 5-16 % (before 36-79 %; the worst are two views 6 cm
apart that no track links to the rest), all ten views -0.45 % (before +0.07 %).

The result says what it did (:class:`PoseRefinement`); corrections larger than
``max_rotation_deg`` / ``max_centre_m`` mean wrong matches or wrong poses and are refused (the
robot poses are kept, the reason given). The sparse points also bound each view's depth range.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from graspview.geometry.se3 import inv_pose, rotation_angle

if TYPE_CHECKING:
    from graspview.geometry.bundle import BundleResult

FloatArray = NDArray[np.float64]

__all__ = ["PoseRefinement", "PoseRefinementConfig", "PoseRefiner"]


@dataclass(frozen=True)
class PoseRefinementConfig:
    """Settings (pixels of the input images, metres, degrees); see the module docstring.

    max_features / contrast_threshold: SIFT per image; detect_width: wider images are shrunk to
    this width for detection (0: never); ratio: Lowe's ratio test; prior_px: how
    far from the robot's epipolar segment a match may lie; min_motion_px: matches moving less are
    camera-fixed content; ransac_px: essential-matrix inlier threshold; min_pair_inliers: fewer
    and the pair gives no matches; accept_px: robot poses whose median track reprojection error
    is at most this are kept as they are; sigma_centre_m / sigma_rotation_deg: the robot prior of
    the adjustment; robust_px: Cauchy scale; max_rotation_deg / max_centre_m: largest correction
    accepted; min_tracks: fewer tracks and nothing is refined; sigma_focal: prior on the relative
    change of the focal length, refined jointly (``None`` keeps the given intrinsics); 1 %, a
    calibrated camera's focal length accuracy: at 3 % it traded against the depth scale with few
    views (see the module docstring), and fixed it cost the ten shelf views (refined +1.5 %)
    0.1 pp of median error and the tissue box 3 pp of completeness;
    max_focal_change: largest change accepted. hand_eye_prior: the corrections follow the hand-eye
    error model of :func:`_hand_eye_prior` (``sigma_hand_eye_*``: the shared correction,
    ``sigma_view_*``: each view's own, per axis; ``sigma_centre_m`` / ``sigma_rotation_deg``
    then unused); off: each view corrected on its own with those two as the prior.
    weak_mode_tol / feature_noise_px: > 0 holds the
    combinations of corrections the images determine worse than this (mrad / mm / 0.1 % of focal
    length) at the robot's values (see :func:`_weak_mode_prior`); off by default: on the ten
    shelf views it moved the depth scale from +0.3 % to -2 to -3 % against the sensor, on 2-5
    view subsets of them it kept the scale within 2 % where the images alone went 3-10 % off
    (measured, not settled: see the issue 16 report).
    """

    enabled: bool = True
    max_features: int = 2000
    contrast_threshold: float = 0.02
    detect_width: int = 640
    ratio: float = 0.75
    prior_px: float = 25.0
    min_motion_px: float = 2.0
    ransac_px: float = 1.5
    min_pair_inliers: int = 15
    accept_px: float = 0.6
    sigma_centre_m: float = 0.01
    sigma_rotation_deg: float = 2.0
    robust_px: float = 2.0
    max_rotation_deg: float = 6.0
    max_centre_m: float = 0.03
    min_tracks: int = 30
    sigma_focal: float | None = 0.01
    weak_mode_tol: float = 0.0
    feature_noise_px: float = 0.5
    max_focal_change: float = 0.08
    hand_eye_prior: bool = True
    sigma_hand_eye_rotation_deg: float = 5.0
    sigma_hand_eye_centre_m: float = 0.02
    sigma_view_rotation_deg: float = 0.3
    sigma_view_centre_m: float = 0.002

    def __post_init__(self) -> None:
        if self.max_features < 50 or not 0.0 < self.ratio < 1.0:
            raise ValueError("need max_features >= 50 and 0 < ratio < 1")
        if min(self.prior_px, self.ransac_px, self.accept_px, self.robust_px) <= 0:
            raise ValueError("pixel tolerances must be positive")
        if self.sigma_centre_m <= 0 or self.sigma_rotation_deg <= 0:
            raise ValueError("prior sigmas must be positive")


@dataclass(frozen=True)
class PoseRefinement:
    """What refinement did. ``T_base_cam`` (S, 4, 4): the poses to use (the given ones when not
    ``applied``); ``reason``: why not, or what was done; ``tracks`` / ``observations``: matched
    points; ``error_before_px`` / ``error_after_px``: median track reprojection error with the
    given / returned poses (input pixels); ``rotation_change_deg`` / ``centre_change_m`` (S,):
    the correction per view; ``depth_range_m`` (S, 2): the 2nd and 98th percentile depth of the
    points each view sees (0 where it sees fewer than 20); ``K`` (S, 3, 3): the intrinsics to use
    (input pixels), the given ones with their focal lengths times ``focal_scale``;
    ``observed_depths`` (N, 4): view, u, v (input pixels) and camera z (metres) of every track
    observation the returned poses explain (within twice ``ransac_px``): sparse depth from the
    images alone, at the features' own pixels (what ``bench mvs-quality`` checks a reference
    depth's registration against)."""

    T_base_cam: FloatArray
    applied: bool
    reason: str
    tracks: int
    observations: int
    error_before_px: float
    error_after_px: float
    rotation_change_deg: FloatArray
    centre_change_m: FloatArray
    depth_range_m: FloatArray
    K: FloatArray
    focal_scale: float = 1.0
    observed_depths: FloatArray = field(default_factory=lambda: np.zeros((0, 4)))


def _grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    import cv2

    return np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), dtype=np.uint8)


def _segment_distance(
    uv_a: FloatArray,
    uv_b: FloatArray,
    K_a: FloatArray,
    K_b: FloatArray,
    T_b_a: FloatArray,
    depth_range: tuple[float, float],
) -> FloatArray:
    """Distance (px) of ``uv_b`` from the projection into b of the ray segment of ``uv_a``
    between the near and the far depth (a's camera z)."""
    rays = np.linalg.inv(K_a) @ np.vstack([uv_a.T, np.ones(len(uv_a))])
    ends = []
    for z in depth_range:
        X = T_b_a[:3, :3] @ (rays * z) + T_b_a[:3, 3:4]
        q = K_b @ X
        with np.errstate(divide="ignore", invalid="ignore"):
            ends.append((q[:2] / q[2]).T)
    a, b = ends
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    t = np.clip(np.sum((uv_b - a) * ab, axis=1) / denom, 0.0, 1.0)
    d = np.linalg.norm(uv_b - (a + t[:, None] * ab), axis=1)
    return np.where(np.isfinite(d), d, np.inf)


class PoseRefiner:
    """Refines posed views (see the module docstring); keeps SIFT features of recent images."""

    def __init__(self, config: PoseRefinementConfig | None = None, cache_size: int = 32) -> None:
        self.config = config if config is not None else PoseRefinementConfig()
        self.cache_size = int(cache_size)
        self._features: OrderedDict[bytes, tuple[FloatArray, NDArray[np.float32]]] = OrderedDict()
        # An episode refines its growing set of views after every new one: a pair's matches
        # depend only on its two images, poses and intrinsics, so they are kept too.
        self._matches: OrderedDict[bytes, tuple[NDArray[np.int64], NDArray[np.int64]]] = (
            OrderedDict()
        )

    def _detect(self, image: NDArray[np.uint8]) -> tuple[FloatArray, NDArray[np.float32]]:
        import cv2

        cfg = self.config
        key = hashlib.sha1(np.ascontiguousarray(image).data).digest()
        key += repr((cfg.max_features, cfg.contrast_threshold, cfg.detect_width)).encode()
        hit = self._features.get(key)
        if hit is not None:
            self._features.move_to_end(key)
            return hit
        sift = cv2.SIFT_create(  # type: ignore[attr-defined]
            nfeatures=cfg.max_features, contrastThreshold=cfg.contrast_threshold
        )
        grey = _grey(image)
        # OpenCV's SIFT first doubles the image; on a half-size image that doubled octave is
        # the full resolution again, at a quarter of the cost (keypoints stay sub-pixel there).
        scale = max(1.0, grey.shape[1] / cfg.detect_width) if cfg.detect_width > 0 else 1.0
        if scale > 1.0:
            size = (round(grey.shape[1] / scale), round(grey.shape[0] / scale))
            grey = np.asarray(cv2.resize(grey, size, interpolation=cv2.INTER_AREA), np.uint8)
        keypoints, descriptors = sift.detectAndCompute(grey, None)
        sx = image.shape[1] / grey.shape[1]
        sy = image.shape[0] / grey.shape[0]
        uv = np.array([k.pt for k in keypoints], dtype=np.float64).reshape(-1, 2)
        uv = (uv + 0.5) * np.array([sx, sy]) - 0.5
        desc = (
            np.zeros((0, 128), np.float32)
            if descriptors is None
            else np.asarray(descriptors, np.float32)
        )
        self._features[key] = (uv, desc)
        while len(self._features) > self.cache_size:
            self._features.popitem(last=False)
        return uv, desc

    def _match(
        self,
        a: int,
        b: int,
        feats: list[tuple[FloatArray, NDArray[np.float32]]],
        K: FloatArray,
        T_base_cam: FloatArray,
        depth_range: tuple[float, float],
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        import cv2

        cfg = self.config
        (uv_a, d_a), (uv_b, d_b) = feats[a], feats[b]
        empty = (np.zeros(0, np.int64), np.zeros(0, np.int64))
        if len(d_a) < cfg.min_pair_inliers or len(d_b) < 2:
            return empty
        # FLANN (3x faster than brute force here) builds randomised trees from OpenCV's global
        # RNG: seeding it makes the matches, and so the poses, the same on every run.
        cv2.setRNGSeed(0)
        matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 32})
        knn = matcher.knnMatch(d_a, d_b, k=2)
        pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn
                 if len(m) == 2 and m[0].distance < cfg.ratio * m[1].distance]  # fmt: skip
        if len(pairs) < cfg.min_pair_inliers:
            return empty
        ia, ib = (np.array(x, dtype=np.int64) for x in zip(*pairs))
        _, first, counts = np.unique(ib, return_index=True, return_counts=True)
        single = np.zeros(len(ib), bool)
        single[first[counts == 1]] = True  # a feature of b claimed by two of a: neither
        T_b_a = inv_pose(T_base_cam[b]) @ T_base_cam[a]
        pa, pb = uv_a[ia], uv_b[ib]
        ok = single & (np.linalg.norm(pa - pb, axis=1) > cfg.min_motion_px)
        ok &= _segment_distance(pa, pb, K[a], K[b], T_b_a, depth_range) <= cfg.prior_px
        ia, ib, pa, pb = ia[ok], ib[ok], pa[ok], pb[ok]
        if len(ia) < cfg.min_pair_inliers:
            return empty
        # Normalised coordinates, so views may have different intrinsics.
        na = (np.linalg.inv(K[a]) @ np.vstack([pa.T, np.ones(len(pa))]))[:2].T
        nb = (np.linalg.inv(K[b]) @ np.vstack([pb.T, np.ones(len(pb))]))[:2].T
        f = 0.5 * (K[a][0, 0] + K[b][1, 1])
        E, inliers = cv2.findEssentialMat(
            na, nb, focal=1.0, pp=(0.0, 0.0), method=cv2.RANSAC, prob=0.999,
            threshold=cfg.ransac_px / f,
        )  # fmt: skip
        if E is None or inliers is None:
            return empty
        keep = inliers.ravel() > 0
        if keep.sum() < cfg.min_pair_inliers:
            return empty
        return ia[keep], ib[keep]

    def refine(
        self,
        images: Sequence[NDArray[np.uint8]],
        K: FloatArray,
        T_base_cam: FloatArray,
        pairs: Sequence[tuple[int, int]],
        depth_range: tuple[float, float],
    ) -> PoseRefinement:
        """Refined poses of ``images`` (K and T_base_cam per image, input pixels) from matches
        between ``pairs`` of views; view 0 stays where it is."""
        cfg = self.config
        S = len(images)
        K = np.asarray(K, np.float64)
        T_in = np.asarray(T_base_cam, np.float64)
        if not cfg.enabled:
            return _unchanged(T_in, K, "pose refinement is off")
        if S < 2 or not pairs:
            return _unchanged(T_in, K, "no pair of views to match")
        feats = [self._detect(np.asarray(im)) for im in images]
        matched = self._chain_tracks(images, feats, K, T_in, pairs, depth_range)
        if matched.count < cfg.min_tracks:
            return _unchanged(
                T_in, K, f"only {matched.count} matched tracks (needs {cfg.min_tracks})",
                matched.count,
            )  # fmt: skip
        tracks, X, err = _consistent_tracks(K, T_in, matched, cfg.prior_px)
        n_tracks, n_obs = tracks.count, len(tracks.v)
        if n_tracks < cfg.min_tracks:
            return _unchanged(T_in, K, f"only {n_tracks} consistent tracks (needs "
                              f"{cfg.min_tracks})", n_tracks, n_obs)  # fmt: skip
        before = float(np.median(err))
        if before <= cfg.accept_px:
            good = err <= 2.0 * cfg.ransac_px
            ranges = _depth_ranges(K, T_in, X, tracks.v, tracks.p, good, S)
            return _unchanged(
                T_in, K, f"the given poses explain the matches (median {before:.2f} px)",
                n_tracks, n_obs, before, ranges, _observed_depths(T_in, X, tracks, good),
            )  # fmt: skip
        return self._adjust(K, T_in, X, tracks, before)

    def _chain_tracks(
        self,
        images: Sequence[NDArray[np.uint8]],
        feats: list[tuple[FloatArray, NDArray[np.float32]]],
        K: FloatArray,
        T_in: FloatArray,
        pairs: Sequence[tuple[int, int]],
        depth_range: tuple[float, float],
    ) -> _Tracks:
        """The pairs' matches chained into tracks (union-find); a track seen twice in one view is
        dropped."""
        parent: dict[tuple[int, int], tuple[int, int]] = {}
        for a, b in pairs:
            ia, ib = self._pair_matches(a, b, images, feats, K, T_in, depth_range)
            for i, j in zip(ia.tolist(), ib.tolist()):
                parent.setdefault((a, i), (a, i))
                parent.setdefault((b, j), (b, j))
                ra, rb = _find(parent, (a, i)), _find(parent, (b, j))
                if ra != rb:
                    parent[ra] = rb
        groups: dict[tuple[int, int], list[tuple[int, int]]] = {}
        for node in list(parent):
            groups.setdefault(_find(parent, node), []).append(node)
        obs_v: list[int] = []
        obs_p: list[int] = []
        obs_uv: list[FloatArray] = []
        n_tracks = 0
        for members in groups.values():
            views = [v for v, _ in members]
            if len(members) < 2 or len(set(views)) != len(views):
                continue  # a chain of matches that meets one view twice is wrong somewhere
            for v, k in members:
                obs_v.append(v)
                obs_p.append(n_tracks)
                obs_uv.append(feats[v][0][k])
            n_tracks += 1
        v_arr = np.asarray(obs_v, np.int64)
        p_arr = np.asarray(obs_p, np.int64)
        uv_arr = np.asarray(obs_uv, np.float64)
        return _Tracks(v_arr, p_arr, uv_arr, n_tracks)

    def _pair_matches(
        self,
        a: int,
        b: int,
        images: Sequence[NDArray[np.uint8]],
        feats: list[tuple[FloatArray, NDArray[np.float32]]],
        K: FloatArray,
        T_in: FloatArray,
        depth_range: tuple[float, float],
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The matches of pair ``(a, b)``, from the cache when its inputs are unchanged."""
        key = hashlib.sha1(repr((self.config, depth_range)).encode())
        for arr in (images[a], images[b], K[a], K[b], T_in[a], T_in[b]):
            key.update(np.ascontiguousarray(arr).data)
        digest = key.digest()
        cached = self._matches.get(digest)
        if cached is None:
            cached = self._match(a, b, feats, K, T_in, depth_range)
            self._matches[digest] = cached
            while len(self._matches) > self.cache_size:
                self._matches.popitem(last=False)
        else:
            self._matches.move_to_end(digest)
        return cached

    def _adjust(
        self, K: FloatArray, T_in: FloatArray, X: FloatArray, tracks: _Tracks, before: float
    ) -> PoseRefinement:
        """Bundle adjustment kept at the robot's metric scale; the given poses stay when it does
        not lower the reprojection error or corrects more than the limits allow."""
        from graspview.geometry.bundle import reprojection_errors

        cfg = self.config
        S = len(T_in)
        v_arr, p_arr, uv_arr = tracks.v, tracks.p, tracks.uv
        result = self._bundle_adjust(K, T_in, X, tracks)
        K_out = result.K
        focal_scale = float(K_out[0, 0, 0] / K[0, 0, 0])
        T_out, X = _keep_metric_scale(T_in, result)
        err_after = reprojection_errors(K_out, T_out, X, v_arr, p_arr, uv_arr)
        after = float(np.median(err_after))
        rot = np.degrees(rotation_angle(T_in[:, :3, :3], T_out[:, :3, :3]))
        shift = np.linalg.norm(T_out[:, :3, 3] - T_in[:, :3, 3], axis=1)
        good = err_after <= 2.0 * cfg.ransac_px
        ranges = _depth_ranges(K_out, T_out, X, v_arr, p_arr, good, S)
        refused = self._refusal(before, after, rot, shift, focal_scale)
        if refused is not None:
            return _unchanged(T_in, K, refused, tracks.count, len(v_arr), before, ranges)
        focal = "" if cfg.sigma_focal is None else (
            f", focal length {100 * (focal_scale - 1):+.2f}%"
        )  # fmt: skip
        return PoseRefinement(
            T_out, True,
            f"poses corrected from {tracks.count} tracks: median reprojection error {before:.2f} "
            f"-> {after:.2f} px, largest correction {rot.max():.2f} deg / "
            f"{1000 * shift.max():.1f} mm" + focal,
            tracks.count, len(v_arr), before, after, rot, shift, ranges, K_out,
            float(focal_scale), _observed_depths(T_out, X, tracks, good),
        )  # fmt: skip

    def _bundle_adjust(
        self, K: FloatArray, T_in: FloatArray, X: FloatArray, tracks: _Tracks
    ) -> BundleResult:
        """Every camera but each group's anchor (and with ``sigma_focal`` the focal length)
        adjusted with the robot poses as a prior: the hand-eye model's, or each view's own (and,
        with ``weak_mode_tol``, the weakly determined corrections held)."""
        from graspview.geometry.bundle import bundle_adjust

        cfg = self.config
        v_arr, p_arr, uv_arr = tracks.v, tracks.p, tracks.uv
        groups = (
            _view_groups(len(T_in), tracks) if cfg.hand_eye_prior else np.zeros(len(T_in), np.int64)
        )
        anchors = sorted(set(groups.tolist()))
        if cfg.hand_eye_prior:
            n_intr = 0 if cfg.sigma_focal is None else 1
            base_prior: FloatArray | None = _hand_eye_prior(T_in, groups, n_intr, cfg)
            # The hand-eye prior holds the poses; the diagonal one (1 m, 1 rad) is only a floor.
            sig_c, sig_r = 1.0, 1.0
        else:
            base_prior, sig_c, sig_r = None, cfg.sigma_centre_m, np.radians(cfg.sigma_rotation_deg)

        def adjust(extra: FloatArray | None) -> BundleResult:
            return bundle_adjust(
                K, T_in, X, v_arr, p_arr, uv_arr,
                fixed=anchors, sigma_centre_m=sig_c, sigma_rotation_rad=sig_r,
                robust_px=cfg.robust_px, sigma_focal=cfg.sigma_focal, extra_prior=extra,
            )  # fmt: skip

        result = adjust(base_prior)
        if cfg.weak_mode_tol > 0 and result.image_information is not None:
            # What the images barely determine, the robot's poses decide: a second adjustment
            # holds those combinations of the corrections at zero (see _weak_mode_prior).
            prior = _weak_mode_prior(result.image_information, cfg)
            if prior is not None:
                result = adjust(prior if base_prior is None else prior + base_prior)
        return result

    def _refusal(
        self,
        before: float,
        after: float,
        rot: FloatArray,
        shift: FloatArray,
        focal_scale: float,
    ) -> str | None:
        """Why an adjustment is refused (no gain, a correction beyond the limits), or ``None``."""
        cfg = self.config
        if not after < before:
            return f"adjustment did not reduce the reprojection error ({before:.2f} px)"
        if rot.max() > cfg.max_rotation_deg or shift.max() > cfg.max_centre_m:
            worst = int(np.argmax(rot / cfg.max_rotation_deg + shift / cfg.max_centre_m))
            return (
                f"the correction of view {worst} ({rot[worst]:.1f} deg, "
                f"{1000 * shift[worst]:.0f} mm) exceeds the limits ({cfg.max_rotation_deg:g} "
                f"deg, {1000 * cfg.max_centre_m:.0f} mm): poses or matches are wrong"
            )
        if abs(focal_scale - 1.0) > cfg.max_focal_change:
            return (
                f"the focal length would change by {100 * (focal_scale - 1):+.1f}% (at most "
                f"{100 * cfg.max_focal_change:g}%): matches or intrinsics are wrong"
            )
        return None


@dataclass(frozen=True)
class _Tracks:
    """Matched points as observations: the view ``v``, track ``p`` and pixel ``uv`` of each;
    ``count`` tracks."""

    v: NDArray[np.int64]
    p: NDArray[np.int64]
    uv: FloatArray
    count: int


def _unchanged(
    T_in: FloatArray,
    K: FloatArray,
    reason: str,
    tracks: int = 0,
    obs: int = 0,
    before: float = np.nan,
    depth_range_m: FloatArray | None = None,
    observed_depths: FloatArray | None = None,
) -> PoseRefinement:
    """The given poses and intrinsics, kept, and why."""
    S = len(T_in)
    return PoseRefinement(
        T_in.copy(), False, reason, tracks, obs, before, before, np.zeros(S), np.zeros(S),
        np.zeros((S, 2)) if depth_range_m is None else depth_range_m, K.copy(), 1.0,
        np.zeros((0, 4)) if observed_depths is None else observed_depths,
    )  # fmt: skip


def _find(parent: dict[tuple[int, int], tuple[int, int]], x: tuple[int, int]) -> tuple[int, int]:
    """The root of ``x``'s set in the union-find forest ``parent`` (compressing the path)."""
    root = x
    while parent.get(root, root) != root:
        root = parent[root]
    while parent.get(x, x) != root:
        parent[x], x = root, parent[x]
    return root


def _consistent_tracks(
    K: FloatArray, T_in: FloatArray, tracks: _Tracks, prior_px: float
) -> tuple[_Tracks, FloatArray, FloatArray]:
    """The tracks triangulated with the robot's poses, less those the poses cannot bring within
    ``prior_px``; their points and reprojection errors."""
    from graspview.geometry.bundle import reprojection_errors, triangulate_tracks

    v_arr, p_arr, uv_arr, n_tracks = tracks.v, tracks.p, tracks.uv, tracks.count
    X = triangulate_tracks(K, T_in, v_arr, p_arr, uv_arr, n_tracks)
    err = reprojection_errors(K, T_in, X, v_arr, p_arr, uv_arr)
    # Tracks the robot's poses cannot bring within the prior's reach are wrong matches.
    bad = np.zeros(n_tracks, bool)
    np.logical_or.at(bad, p_arr, ~(err <= prior_px))
    keep = ~bad[p_arr]
    renumber = -np.ones(n_tracks, np.int64)
    renumber[~bad] = np.arange(int((~bad).sum()))
    v_arr, p_arr, uv_arr = v_arr[keep], renumber[p_arr[keep]], uv_arr[keep]
    X, err = X[~bad], err[keep]
    return _Tracks(v_arr, p_arr, uv_arr, len(X)), X, err


def _keep_metric_scale(T_in: FloatArray, result: BundleResult) -> tuple[FloatArray, FloatArray]:
    """The adjusted poses and points with the relative translations scaled so that the kinematic
    fit (the paper's online alignment) gives exactly lambda = 1."""
    from graspview.geometry.motion_scale import fit_scale

    T_out = result.T_base_cam
    T_cam_model = inv_pose(T_out) @ T_out[0]
    fit = fit_scale(T_in, T_cam_model)
    T_cam0_cam = inv_pose(T_out[0]) @ T_out
    T_cam0_cam[:, :3, 3] *= fit.scale
    T_out = T_out[0] @ T_cam0_cam
    T_ba0 = result.T_base_cam[0]  # the points are in the adjustment's frame
    X_cam0 = (result.points_base - T_ba0[:3, 3]) @ T_ba0[:3, :3]
    X = (fit.scale * X_cam0) @ T_out[0][:3, :3].T + T_out[0][:3, 3]
    return T_out, X


def _weak_mode_prior(information: FloatArray, cfg: PoseRefinementConfig) -> FloatArray | None:
    """A strong prior on the combinations of camera corrections the images determine worse than
    ``weak_mode_tol`` (milliradians / millimetres, at ``feature_noise_px`` of feature noise), or
    ``None`` when there is none.

    With few views, or baselines along one line, a rotation about the axis across a baseline
    shifts pixels along the epipolar lines almost exactly as a change of every depth does; the
    images then tell it only from second-order effects that unmodelled lens distortion or a
    slightly wrong focal length bias. On the real shelf views, 2-5 view subsets corrected by the
    images alone came out 3-10 % too deep or too shallow, against 1-4 % with the robot's poses.
    """
    # radians, metres, focal scale -> milliradians, millimetres, tenths of a percent
    D = np.full(information.shape[0], 1000.0)
    scaled = information / np.outer(D, D)
    values, vectors = np.linalg.eigh(0.5 * (scaled + scaled.T))
    sigma = cfg.feature_noise_px / np.sqrt(np.maximum(values, 1e-18))
    weak = vectors[:, sigma > cfg.weak_mode_tol]
    if weak.shape[1] == 0:
        return None
    strong = (weak @ weak.T) / (0.1 * cfg.weak_mode_tol) ** 2
    return strong * np.outer(D, D)


def _view_groups(S: int, tracks: _Tracks) -> NDArray[np.int64]:
    """Per view, the first view of its group: the views that tracks connect (a view without
    tracks is a group of its own). Each group's first view is its anchor: nothing in the images
    ties one group to another, so each stays where the robot put it."""
    parent = list(range(S))

    def root(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    first_view: dict[int, int] = {}
    for v, p in zip(tracks.v.tolist(), tracks.p.tolist()):
        if p in first_view:
            ra, rb = root(first_view[p]), root(v)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
        else:
            first_view[p] = v
    return np.array([root(v) for v in range(S)], np.int64)


def _corrections(T_in: FloatArray, T_out: FloatArray, free: NDArray[np.bool_]) -> FloatArray:
    """The bundle adjustment's stacked corrections of the ``free`` cameras: rotation vector of
    ``R_out R_in^T`` (base -> camera rotations) and centre shift."""
    from scipy.spatial.transform import Rotation

    R_in = np.swapaxes(T_in[free, :3, :3], 1, 2)
    R_out = np.swapaxes(T_out[free, :3, :3], 1, 2)
    rot = Rotation.from_matrix(R_out @ np.swapaxes(R_in, 1, 2)).as_rotvec()
    return np.concatenate([rot, T_out[free, :3, 3] - T_in[free, :3, 3]], axis=1).ravel()


def _hand_eye_poses(T_in: FloatArray, group_anchor: NDArray[np.int64], p: FloatArray) -> FloatArray:
    """The poses with one camera-frame correction ``p`` (rotation vector, translation) applied to
    every view, ``T_i @ dX``, each group then moved rigidly so that its anchor
    (``group_anchor[i]``) stays put."""
    from scipy.spatial.transform import Rotation

    dX = np.eye(4)
    dX[:3, :3] = Rotation.from_rotvec(p[:3]).as_matrix()
    dX[:3, 3] = p[3:]
    T = T_in @ dX
    return T_in[group_anchor] @ inv_pose(T[group_anchor]) @ T


def _hand_eye_prior(
    T_in: FloatArray, groups: NDArray[np.int64], n_intr: int, cfg: PoseRefinementConfig
) -> FloatArray:
    """Information matrix on the stacked corrections (every view but its group's anchor, see
    :func:`_view_groups`, then ``n_intr`` intrinsics left free) of the hand-eye error model.

    A robot camera's pose is kinematics times a hand-eye calibration. An error of the calibration
    is one rigid correction shared by every view, and relative to an anchored view it moves the
    others by an amount that grows with their rotation from it; what is left per view (joint
    readings, timing) is small. On the ten shelf views the free adjustment's corrections (up to
    3.6 deg, growing with the yaw from view 0) were explained by one 4.2 deg hand-eye rotation to
    0.25-0.7 deg and 1-5 mm per view. So the corrections are a priori ``J d + e``: ``d`` (6) the
    shared correction (``sigma_hand_eye_*``, loose), ``e`` per view (``sigma_view_*``, tight),
    ``J`` the linearised effect of ``d`` (finite differences); the prior is the inverse of
    ``J S_d J^T + S_e``. ``sigma_view_*`` (0.3 deg, 2 mm per axis) are those residuals' RMS, not a
    tuned value. A per-view correction beyond that costs what it should: with few views and
    short baselines, a rotation about the axis across a baseline reads as a change of every depth,
    and the images alone set it 3-79 % off on 3-5 view subsets.
    """
    free = groups != np.arange(len(T_in))
    F = int(free.sum())
    base = _corrections(T_in, T_in, free)
    J = np.zeros((6 * F, 6))
    h = 1e-6
    for k in range(6):
        step = np.zeros(6)
        step[k] = h
        J[:, k] = (_corrections(T_in, _hand_eye_poses(T_in, groups, step), free) - base) / h
    S_d = np.diag(
        [np.radians(cfg.sigma_hand_eye_rotation_deg) ** 2] * 3
        + [cfg.sigma_hand_eye_centre_m**2] * 3
    )
    S_e = np.diag(
        np.tile(
            [np.radians(cfg.sigma_view_rotation_deg) ** 2] * 3 + [cfg.sigma_view_centre_m**2] * 3, F
        )
    )
    info = np.zeros((6 * F + n_intr, 6 * F + n_intr))
    info[: 6 * F, : 6 * F] = np.linalg.inv(J @ S_d @ J.T + S_e)
    return 0.5 * (info + info.T)


def _observed_depths(
    T_base_cam: FloatArray, X: FloatArray, tracks: _Tracks, good: NDArray[np.bool_]
) -> FloatArray:
    """(N, 4): view, u, v and camera z of the ``good`` observations of the points ``X``."""
    T_cam_base = inv_pose(T_base_cam)[tracks.v[good]]
    Xg = X[tracks.p[good]]
    z = np.einsum("nj,nj->n", T_cam_base[:, 2, :3], Xg) + T_cam_base[:, 2, 3]
    uv = tracks.uv[good]
    return np.column_stack([tracks.v[good], uv, z])[z > 0]


def _depth_ranges(
    K: FloatArray,
    T_base_cam: FloatArray,
    X: FloatArray,
    v: NDArray[np.int64],
    p: NDArray[np.int64],
    good: NDArray[np.bool_],
    S: int,
) -> FloatArray:
    out = np.zeros((S, 2))
    T_cam_base = inv_pose(T_base_cam)
    for s in range(S):
        sel = good & (v == s)
        if sel.sum() < 20:
            continue
        Xs = X[p[sel]]
        z = Xs @ T_cam_base[s][2, :3] + T_cam_base[s][2, 3]
        z = z[z > 0]
        if len(z) >= 20:
            out[s] = np.percentile(z, [2.0, 98.0])
    return out

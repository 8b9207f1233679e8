"""``mvs`` on real posed RGB-D views of a shelf (``../shared/data/apc16-shelf-dev``), against the
sensor's depth: the figures of issue 16 on a few views, with a small margin. Skipped where the
shared data is absent."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "apc16-shelf-dev"

pytestmark = pytest.mark.skipif(
    not (DATA / "poses.json").is_file(), reason=f"real posed views not found at {DATA}"
)

# The reference view with its two nearest neighbours (one sideways + 12 deg yaw, one 6 cm
# higher + 10 deg pitch): the smallest set the figures are stated for.
VIEWS = (0, 5, 1)


@pytest.fixture(scope="module")
def shelf():
    from graspview.capture.posed_folder import load_posed_folder
    from graspview.perception.base import ReconstructionHints
    from graspview.perception.mvs import MVSGeometry

    folder = load_posed_folder(DATA)
    idx = list(VIEWS)
    hints = ReconstructionHints(
        K=np.tile(folder.K, (len(idx), 1, 1)), T_base_cam=folder.T_base_cam[idx]
    )
    result = MVSGeometry().stereo([folder.images[i] for i in idx], hints)
    return folder, idx, result


def test_real_views_depth_error_and_completeness(shelf) -> None:
    from graspview.bench.mvs_quality import depth_errors

    folder, idx, result = shelf
    recon = result.reconstruction
    # The given poses are several pixels off; refinement corrects them, keeping lambda = 1.
    refinement = result.refinement
    assert refinement is not None and refinement.applied, refinement
    assert refinement.error_before_px > 1.5 and refinement.error_after_px < 0.5
    for s, i in enumerate(idx):
        assert result.views[s].status.value == "ok"
        err = depth_errors(recon, s, folder.depth[i])
        assert err.size > 10000
        assert np.median(np.abs(err)) < 0.014  # issue 16: <= 1.5 %; measured 1.05-1.20 %
        # issue 16: box >= 50 %, stems >= 60 %; measured box 75-86 %, stems 71-98 %
        for name, least in (("kleenex_tissue_box", 0.65), ("creativity_chenille_stems", 0.6)):
            mask = folder.masks[name][i]
            if mask is not None and mask.any():
                grid = recon.mask_to_grid(mask)
                assert (recon.confidence[s][grid] > 0).mean() >= least, (name, i)


def test_real_views_reference_registration_is_checked_against_image_points(shelf) -> None:
    # The sensor's depth of these three views sits within 3 px of their images (2 px with the
    # poses before the hand-eye model; frame 9 3 px since): moving the reference by it changes
    # the error by < 0.1 pp (frame 9: 0.17 pp since).
    from graspview.bench.mvs_quality import (
        depth_errors,
        reference_registration,
        shifted_reference,
    )

    folder, idx, result = shelf
    observed = result.refinement.observed_depths
    for s, i in enumerate(idx):
        found = reference_registration(observed[observed[:, 0] == s, 1:], folder.depth[i])
        assert found is not None and found.points >= 100 and found.shift_px is not None
        du, dv = found.shift_px
        assert abs(du) <= 3 and abs(dv) <= 2, (i, du, dv)
        raw = np.median(np.abs(depth_errors(result.reconstruction, s, folder.depth[i])))
        moved = shifted_reference(folder.depth[i], (du, dv))
        at_shift = np.median(np.abs(depth_errors(result.reconstruction, s, moved)))
        assert abs(at_shift - raw) < 0.0025


@pytest.mark.slow
def test_all_ten_views_figures_and_the_misregistered_reference() -> None:
    # Issue 16's figures on the ten views (bench mvs-quality --data), and what the bias of the
    # five views right of the shelf's centre is: their sensor depth sits 4-6 px left of their
    # images (the pose refinement's feature points say so, the dense stereo playing no part), and
    # against the reference moved back the error of every view is about 1 %.
    from graspview.bench.mvs_quality import mvs_quality_folder

    payload = mvs_quality_folder(DATA)
    rows = {r["view"][-2:]: r for r in payload["rows"]}
    assert len(rows) == 10 and all(r["status"] == "ok" for r in rows.values())
    assert payload["summary"]["worst_median_rel_error"] < 0.016
    for view, row in rows.items():
        # Measured 2026-12-22 with the hand-eye model: the five right views -3 to -5 px (000004:
        # no offset within 1 %), the others 0 to -4 px (before it 0 to -3 px): the offset the
        # check finds moves with the sparse points' depth scale (-0.45 % now, +0.07 % before).
        if row["reference_shift_px"] is None:
            assert view == "04", row
            continue
        du, _ = row["reference_shift_px"]
        assert (du <= -3) if view in ("03", "04", "05", "13", "14") else (abs(du) <= 4), row
        assert row["median_rel_error_at_shift"] < 0.0125, row
    completeness = payload["summary"]["min_completeness"]
    assert completeness["kleenex_tissue_box"] >= 0.5
    assert completeness["creativity_chenille_stems"] >= 0.6


def test_real_views_metric_frames_check_against_kinematics(shelf) -> None:
    from graspview.geometry.motion_scale import fit_scale

    folder, idx, result = shelf
    fit = fit_scale(folder.T_base_cam[idx], result.reconstruction.T_cam_model)
    assert fit.scale == pytest.approx(1.0, abs=1e-6)  # the pipeline's metric check


def test_real_views_without_pose_refinement_barely_match() -> None:
    # What the issue saw: with the robot's poses as given, a sideways pair matches almost
    # nothing (the epipolar lines are off by several pixels).
    from graspview.capture.posed_folder import load_posed_folder
    from graspview.perception.base import ReconstructionHints
    from graspview.perception.mvs import MVSConfig, MVSGeometry
    from graspview.perception.pose_refinement import PoseRefinementConfig

    folder = load_posed_folder(DATA, load_depth_images=False, load_masks=False)
    hints = ReconstructionHints(K=np.tile(folder.K, (2, 1, 1)), T_base_cam=folder.T_base_cam[:2])
    images = list(folder.images[:2])
    off = MVSGeometry(MVSConfig(refinement=PoseRefinementConfig(enabled=False))).stereo(
        images, hints
    )
    on = MVSGeometry().stereo(images, hints)
    assert off.views[0].confident_fraction < 0.5 * on.views[0].confident_fraction


def _sparse_depth_bias(folder, idx, config) -> float:
    """Median signed relative difference of the pose refinement's sparse image depths (all pairs
    of the views ``idx`` matched) from the sensor's depth at the same pixels (3x3 median)."""
    import itertools
    import warnings

    from graspview.perception.mvs import MVSConfig
    from graspview.perception.pose_refinement import PoseRefiner

    K = np.tile(folder.K, (len(idx), 1, 1))
    refinement = PoseRefiner(config).refine(
        [folder.images[i] for i in idx], K, folder.T_base_cam[idx],
        list(itertools.combinations(range(len(idx)), 2)), MVSConfig().depth_range_m,
    )  # fmt: skip
    assert refinement.applied, refinement.reason
    ratios = []
    for s, i in enumerate(idx):
        obs = refinement.observed_depths[refinement.observed_depths[:, 0] == s]
        ref = folder.depth[i]
        u = np.rint(obs[:, 1]).astype(int)
        v = np.rint(obs[:, 2]).astype(int)
        H, W = ref.shape
        window = np.stack([ref[np.clip(v + a, 0, H - 1), np.clip(u + b, 0, W - 1)]
                           for a in (-1, 0, 1) for b in (-1, 0, 1)]).astype(np.float64)  # fmt: skip
        window[window <= 0] = np.nan
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-empty window: NaN
            z_ref = np.nanmedian(window, axis=0)
        ok = np.isfinite(z_ref)
        ratios.append(obs[ok, 3] / z_ref[ok] - 1.0)
    return float(np.median(np.concatenate(ratios)))


# Fixed before measuring: the two halves of the folder in capture order and the three views of the
# figures above (not chosen by their result). Measured (2026-12-22) with the hand-eye model: -0.26,
# +0.52, -0.25 % (all ten views +0.14 %); each view corrected on its own with a free focal length
# (the model before): +1.65, +0.89, +0.38 % (+0.11 %). The margin is the sensor's own agreement.
FEW_VIEW_SUBSETS = ((0, 1, 2, 3, 4), (5, 6, 7, 8, 9), (0, 5, 1))


@pytest.mark.parametrize("idx", FEW_VIEW_SUBSETS)
def test_few_views_keep_the_metric_depth_scale(idx) -> None:
    # Issue 16's held-out failure: with few views the refinement's free corrections traded
    # against depth scale. The sparse image depths (the stereo's scale) against the sensor's.
    from graspview.capture.posed_folder import load_posed_folder
    from graspview.perception.pose_refinement import PoseRefinementConfig

    folder = load_posed_folder(DATA, load_masks=False)
    bias = _sparse_depth_bias(folder, list(idx), PoseRefinementConfig())
    assert abs(bias) < 0.01, bias


def test_two_views_linked_to_nothing_else_keep_their_scale() -> None:
    # Views 0 and 5 (6 cm apart) share tracks, view 4 shares none with them: a two-view problem
    # whose depth scale the images barely fix. Found in the subset sweep (the worst 3-view subset
    # before): each view corrected on its own it came out +78 % deep; under the hand-eye model,
    # with view 4 its own group, +3.1 %.
    from graspview.capture.posed_folder import load_posed_folder
    from graspview.perception.pose_refinement import PoseRefinementConfig

    folder = load_posed_folder(DATA, load_masks=False)
    assert abs(_sparse_depth_bias(folder, [0, 4, 5], PoseRefinementConfig())) < 0.05

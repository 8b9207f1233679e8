"""The bench's check of a reference depth's registration against sparse image points
(:func:`graspview.bench.mvs_quality.reference_registration`), on synthetic slanted planes."""

from __future__ import annotations

import numpy as np

from graspview.bench.mvs_quality import reference_registration, shifted_reference

H, W = 480, 640


def _plane(slope_u: float, slope_v: float) -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    return 0.5 + slope_u * (u - W / 2) + slope_v * (v - H / 2)


def _misregistered(depth: np.ndarray, shift: tuple[int, int]) -> np.ndarray:
    """A sparse reference (every other pixel, a sensor's dot pattern) whose value for the point
    seen at image pixel (u, v) sits at (u + du, v + dv)."""
    du, dv = shift
    ref = np.zeros_like(depth)
    ref[max(0, dv) : min(H, H + dv), max(0, du) : min(W, W + du)] = depth[
        max(0, -dv) : min(H, H - dv), max(0, -du) : min(W, W - du)
    ]
    ref[::2, ::2] = 0.0
    ref[1::2, 1::2] = 0.0
    return ref


def _points(depth: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = rng.uniform(40, W - 40, n)
    v = rng.uniform(40, H - 40, n)
    z = depth[np.rint(v).astype(int), np.rint(u).astype(int)] * (1 + rng.normal(0, 0.002, n))
    return np.column_stack([u, v, z])


def test_a_known_offset_is_found_and_undone() -> None:
    depth = _plane(0.0012, -0.0008)  # slanted both ways: both offsets are pinned
    ref = _misregistered(depth, (-5, 2))
    found = reference_registration(_points(depth, 300), ref)
    assert found is not None
    assert found.shift_px == (-5, 2) and found.points > 250 and found.median_rel_diff < 0.005
    moved = shifted_reference(ref, found.shift_px)
    both = (moved > 0) & (depth > 0)
    np.testing.assert_allclose(moved[both], depth[both], rtol=1e-12)


def test_a_registered_reference_gives_no_offset() -> None:
    depth = _plane(0.0012, 0.0006)
    found = reference_registration(_points(depth, 300), _misregistered(depth, (0, 0)))
    assert found is not None and found.shift_px == (0, 0)


def test_an_offset_no_slant_reveals_is_not_claimed() -> None:
    # Slanted only across u: a vertical offset changes nothing, so none is reported.
    depth = _plane(0.0012, 0.0)
    found = reference_registration(_points(depth, 300), _misregistered(depth, (3, 4)))
    assert found is not None and found.shift_px == (3, 0)


def test_a_scale_difference_is_not_called_a_registration() -> None:
    # Points 4 % deeper than the reference everywhere: no offset brings them within the 1 % of a
    # sensor's noise, so none is given.
    depth = _plane(0.0012, 0.0006)
    points = _points(depth, 300)
    points[:, 2] *= 1.04
    found = reference_registration(points, _misregistered(depth, (0, 0)))
    assert found is not None and found.shift_px is None and "depth scale" in found.note
    # an offset beyond the search
    found = reference_registration(_points(depth, 300), _misregistered(depth, (12, 0)))
    assert found is not None and found.shift_px is None and "beyond 8 px" in found.note


def test_too_few_points_give_no_estimate() -> None:
    depth = _plane(0.0012, 0.0006)
    assert reference_registration(_points(depth, 20), _misregistered(depth, (2, 0))) is None

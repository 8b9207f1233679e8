"""The depth scale of ``mvs``'s pose refinement on every k-view subset of a posed folder.

For each subset: the pairs ``mvs`` would match, the pose refinement on them, and the median signed
relative difference of its sparse image depths (the stereo's scale) from the folder's depth at the
same pixels (3x3 median), with each view's reference moved by the registration offset the bench's
check finds on all views with the default refinement (a fixed property of the reference). Only the
refinement runs (no dense stereo): ~0.4 s per subset. How the README's few-view table (issue 16)
was measured, on the dev folder only.

Usage: ``.venv/bin/python scripts/mvs_subset_scale.py DIR --sizes 3,4,5 [--set NAME=VALUE ...]``
(``--set`` overrides a ``PoseRefinementConfig`` field, a JSON value: ``--set sigma_focal=0.03``;
``--shift-set`` the same for the refinement the offsets are found with). The README's table:
``--shift-set hand_eye_prior=false --shift-set sigma_focal=0.03`` (the offsets of the refinement
before the hand-eye model) and, for "before", ``--set`` with the same two.
"""

from __future__ import annotations

import argparse
import itertools
import json
import warnings
from typing import Any

import numpy as np

from graspview.bench.mvs_quality import reference_registration, shifted_reference
from graspview.capture.posed_folder import load_posed_folder
from graspview.perception.mvs import MVSConfig, MVSGeometry
from graspview.perception.pose_refinement import PoseRefinement, PoseRefinementConfig


def _refine(geometry: MVSGeometry, folder: Any, idx: list[int]) -> PoseRefinement | None:
    images = [folder.images[i] for i in idx]
    K = np.tile(folder.K, (len(idx), 1, 1))
    cameras = geometry._cameras(  # the pairs and refinement exactly as mvs runs them
        images, geometry._frames(images), K, folder.T_base_cam[idx], geometry.config.depth_range_m
    )
    return cameras.refinement


def _reference_at(ref: Any, uv: Any) -> Any:
    H, W = ref.shape
    u, v = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    window = np.stack([ref[np.clip(v + a, 0, H - 1), np.clip(u + b, 0, W - 1)]
                       for a in (-1, 0, 1) for b in (-1, 0, 1)]).astype(np.float64)  # fmt: skip
    window[window <= 0] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-empty window: NaN
        return np.nanmedian(window, axis=0)


def _bias(refinement: PoseRefinement | None, idx: list[int], refs: list[Any]) -> float | None:
    if refinement is None or not len(refinement.observed_depths):
        return None
    obs = refinement.observed_depths
    ratios = []
    for s, i in enumerate(idx):
        o = obs[obs[:, 0] == s]
        z = _reference_at(refs[i], o[:, 1:3])
        ok = np.isfinite(z) & (z > 0)
        ratios.append(o[ok, 3] / z[ok] - 1.0)
    return float(np.median(np.concatenate(ratios)))


def _settings(items: list[str]) -> dict[str, Any]:
    return {k: json.loads(v) for k, v in (item.split("=", 1) for item in items)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("--sizes", default="3,4,5")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--shift-set", action="append", default=[], metavar="NAME=VALUE",
                        help="the refinement the registration offsets are found with")  # fmt: skip
    args = parser.parse_args()
    overrides = _settings(args.set)
    folder = load_posed_folder(args.data)
    S = len(folder.images)
    everything = list(range(S))
    shift_config = PoseRefinementConfig(**_settings(args.shift_set))
    default = _refine(MVSGeometry(MVSConfig(refinement=shift_config)), folder, everything)
    assert default is not None
    refs = []
    for s in everything:
        obs = default.observed_depths
        check = reference_registration(obs[obs[:, 0] == s, 1:], folder.depth[s])
        shift = check.shift_px if check is not None and check.shift_px is not None else (0, 0)
        refs.append(shifted_reference(folder.depth[s], shift))
    geometry = MVSGeometry(MVSConfig(refinement=PoseRefinementConfig(**overrides)))
    print(f"{args.data}: {S} views, refinement {overrides or 'default'}")
    for k in [S] + [int(x) for x in args.sizes.split(",")]:
        rows = []
        for idx in itertools.combinations(everything, k):
            bias = _bias(_refine(geometry, folder, list(idx)), list(idx), refs)
            if bias is not None:
                rows.append(bias)
                print(f"  {idx}: {100 * bias:+.2f} %", flush=True)
        b = np.abs(np.array(rows))
        if len(b):
            print(
                f"{k} views, {len(b)} subsets with points: median |bias| "
                f"{100 * np.median(b):.2f} %, 90th pct {100 * np.quantile(b, 0.9):.2f} %, "
                f"worst {100 * b.max():.2f} %"
            )


if __name__ == "__main__":
    main()

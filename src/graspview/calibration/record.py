"""What a calibration run leaves behind: the ``handeye.json`` record (schema
``graspview.handeye/1``), the captured frames as a views folder, and the images with the
detections drawn.

A room of its own because every source of views (a views folder, the sim rig, a real cell) writes
the same files, while the procedure (:mod:`graspview.calibration.procedure`) writes nothing and
the command (:mod:`graspview.commands.calibrate`) only decides where and when.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.calibration.charuco import CharucoBoardSpec
from graspview.calibration.folder import board_json, write_view_folder
from graspview.calibration.procedure import CalibrationOutcome, CalibrationView, CapturedFrame

FloatArray = NDArray[np.float64]

SCHEMA = "graspview.handeye/1"

#: Everything a calibration run may write into ``--out`` (one run's set).
CALIBRATION_OUTPUTS: tuple[str, ...] = (
    "handeye.json",
    "views",
    "images",
    "board.json",
    "intrinsics.json",
    "poses.json",
)


def calibration_record(
    outcome: CalibrationOutcome,
    board: CharucoBoardSpec,
    K: FloatArray,
    dist: FloatArray | None = None,
    *,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The calibration record written to ``handeye.json`` (schema ``graspview.handeye/1``).

    ``status`` is ``"accepted"`` or ``"rejected"``; a rejected record keeps every figure (the
    estimates, the gate's criteria and hints) but its top-level ``T_ee_cam`` is ``null``, so
    nothing that reads the record can take a refused mount for a calibration.
    """
    result = outcome.result
    est = {}
    if result is not None:
        est = {
            e.method: {
                "T_ee_cam": e.T_ee_cam.tolist(),
                "T_base_board": e.T_base_board.tolist(),
                "residuals": e.residuals.as_dict(),
            }
            for e in result.estimates
        }
    return {
        "schema": SCHEMA,
        "status": "accepted" if outcome.accepted else "rejected",
        "best_method": None if result is None else result.best_method,
        "T_ee_cam": result.best.T_ee_cam.tolist() if outcome.accepted and result else None,
        "gate": outcome.gate.as_dict(),
        "estimates": est,
        "failures": {} if result is None else dict(result.failures),
        "solve": {
            "seconds": None if result is None else result.seconds,
            "total_seconds": outcome.seconds,
            "holdout_folds": 0 if result is None else result.holdout_folds,
            "notes": [] if result is None else list(result.notes),
        },
        "board": board_json(board),
        "K": np.asarray(K).tolist(),
        "dist": None if dist is None else np.asarray(dist).reshape(-1).tolist(),
        "views": [
            {
                "image": v.image,
                "T_base_ee": v.T_base_ee.tolist(),
                "T_cam_board": v.detection.T_cam_board.tolist(),
                "q": None if v.q is None else v.q.tolist(),
                "n_corners": v.detection.n_corners,
                "pnp_rms_px": v.detection.reprojection_rms_px,
            }
            for v in outcome.views
        ],
        "skipped": list(outcome.skipped),
        **(extra or {}),
    }


def save_detection_images(out: Path, views: Sequence[CalibrationView]) -> None:
    """Each view's image with its board detection drawn, as ``out/views/view_NN.png``."""
    from PIL import Image

    from graspview.calibration.charuco import draw_detection

    folder = out / "views"
    folder.mkdir(parents=True, exist_ok=True)
    for i, v in enumerate(views):
        Image.fromarray(draw_detection(v.rgb, v.detection)).save(folder / f"view_{i:02d}.png")


def save_frames(
    out: Path, board: CharucoBoardSpec, K: FloatArray, frames: Sequence[CapturedFrame]
) -> None:
    """The captured frames as a views folder in ``out`` (``--from out`` solves them again)."""
    if frames:
        write_view_folder(
            out,
            board,
            K,
            None,
            [f.rgb for f in frames],
            [f.T_base_ee for f in frames],
            names=[f.name for f in frames],
            q=[f.q for f in frames],
        )


def missed_frames(
    frames: Sequence[CapturedFrame], views: Sequence[CalibrationView]
) -> list[tuple[str, NDArray[np.uint8]]]:
    """A few frames in which no view was found (name, image), for the board-description hints."""
    used = {v.image for v in views}
    return [(f.name, f.rgb) for f in frames if f.name not in used][:6]


__all__ = [
    "CALIBRATION_OUTPUTS",
    "SCHEMA",
    "calibration_record",
    "missed_frames",
    "save_detection_images",
    "save_frames",
]

"""Hand-eye calibration of the wrist camera: ChArUco boards, ``T_ee_cam`` solvers, the quality
gate, the views folder, the capture loop and the sim rig (the ``graspview calibrate`` command
itself is :mod:`graspview.commands.calibrate`).

Submodules import OpenCV / MuJoCo only inside their functions, so importing them is cheap:

- :mod:`graspview.calibration.charuco`: board definition, image, detection, board pose (PnP);
- :mod:`graspview.calibration.handeye`: :func:`solve_hand_eye` (Tsai, Park, ... + refinement,
  bounded by a :class:`SolveBudget`), residuals, typed errors;
- :mod:`graspview.calibration.gate`: :func:`check_calibration`, the quality gate, and the hints
  for common mistakes;
- :mod:`graspview.calibration.folder`: the views folder (board.json, intrinsics.json,
  poses.json, images) that ``calibrate --from`` reads and every run writes;
- :mod:`graspview.calibration.procedure`: detect, solve and judge, for any source of views;
- :mod:`graspview.calibration.capture_loop`: the capture loop shared by sim and real robots;
- :mod:`graspview.calibration.record`: the ``handeye.json`` record and the files a run saves;
- :mod:`graspview.calibration.sim_capture`: the simulated board + arm rig.
"""

from __future__ import annotations

from graspview.calibration.charuco import CharucoBoardSpec, CharucoDetection, detect_charuco
from graspview.calibration.gate import GateLimits, GateReport, check_calibration
from graspview.calibration.handeye import (
    BoardNotDetectedError,
    CalibrationError,
    HandEyeEstimate,
    HandEyeResiduals,
    HandEyeResult,
    InvalidPoseError,
    SolveBudget,
    TooFewViewsError,
    solve_hand_eye,
)

__all__ = [
    "BoardNotDetectedError",
    "CalibrationError",
    "CharucoBoardSpec",
    "CharucoDetection",
    "GateLimits",
    "GateReport",
    "HandEyeEstimate",
    "HandEyeResiduals",
    "HandEyeResult",
    "InvalidPoseError",
    "SolveBudget",
    "TooFewViewsError",
    "check_calibration",
    "detect_charuco",
    "solve_hand_eye",
]

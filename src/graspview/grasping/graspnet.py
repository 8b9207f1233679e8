"""Adapter for graspnet-baseline (Fang et al., GraspNet-1Billion) on a GPU.

graspnet-baseline is not on PyPI and its PointNet++ / KNN ops are CUDA extensions, so users install
it themselves: clone https://github.com/graspnet/graspnet-baseline, build ``pointnet2`` and
``knn`` (``python setup.py install`` in each), ``pip install graspnetAPI`` (it pins ``numpy<2``:
use a separate environment) and download a checkpoint (``checkpoint-rs.tar`` or
``checkpoint-kn.tar``). Point ``repo_dir`` (or ``$GRASPNET_BASELINE_DIR``) at the clone.

What the adapter does, as in the paper: sample 20000 camera-frame points of the scene around the
object, run the network, decode the grasps (already GraspGroup rows in our convention: x =
approach), drop those the model-free collision detector flags against the scene cloud, keep the
grasps whose centre lies on the object, NMS, sort.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from graspview.errors import MissingExtraError
from graspview.grasping.base import GRASP_ROW_SIZE, GraspPlanningError, GraspSet
from graspview.hardware.gripper import check_points

_INSTALL_HINT = (
    "graspnet-baseline is not on PyPI: clone github.com/graspnet/graspnet-baseline, build its "
    "pointnet2 and knn CUDA ops, `pip install graspnetAPI`, and pass repo_dir= (or set "
    "GRASPNET_BASELINE_DIR)"
)


def _import_graspnet(repo_dir: Path | None) -> tuple[Any, Any, Any, Any]:
    """Import torch, GraspNet/pred_decode, ModelFreeCollisionDetector and GraspGroup, or raise
    :class:`MissingExtraError` naming what is missing."""
    try:
        import torch
    except ImportError as exc:
        raise MissingExtraError("the graspnet planner", "graspnet", "torch", _INSTALL_HINT) from exc
    if repo_dir is not None:
        for sub in ("models", "utils", "dataset"):
            path = str(repo_dir / sub)
            if path not in sys.path:
                sys.path.append(path)
    try:
        from graspnet import GraspNet, pred_decode  # graspnet-baseline/models/graspnet.py
    except ImportError as exc:
        raise MissingExtraError(
            "the graspnet planner", "graspnet", "graspnet", _INSTALL_HINT
        ) from exc
    try:
        from collision_detector import ModelFreeCollisionDetector  # graspnet-baseline/utils
    except ImportError as exc:
        raise MissingExtraError(
            "the graspnet planner", "graspnet", "collision_detector", _INSTALL_HINT
        ) from exc
    try:
        from graspnetAPI import GraspGroup
    except ImportError as exc:
        raise MissingExtraError(
            "the graspnet planner", "graspnet", "graspnetAPI", _INSTALL_HINT
        ) from exc
    return torch, (GraspNet, pred_decode), ModelFreeCollisionDetector, GraspGroup


class GraspNetPlanner:
    """graspnet-baseline behind the :class:`~graspview.grasping.base.GraspPlanner` protocol.

    The network is built and the checkpoint loaded at construction (so a bad path fails early).
    ``object_radius``: a grasp belongs to the object when its centre is within this distance of
    an object point.
    """

    name = "graspnet"

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        *,
        repo_dir: str | Path | None = None,
        device: str = "cuda",
        num_points: int = 20000,
        collision_thresh: float = 0.01,
        collision_voxel: float = 0.01,
        approach_dist: float = 0.05,
        object_radius: float = 0.02,
        scene_crop_margin: float = 0.15,
    ) -> None:
        repo = repo_dir or os.environ.get("GRASPNET_BASELINE_DIR")
        self._torch, (GraspNet, pred_decode), self._detector_cls, self._grasp_group = (
            _import_graspnet(Path(repo) if repo else None)
        )
        if checkpoint is None:
            raise GraspPlanningError(
                "the graspnet planner needs checkpoint= (e.g. checkpoint-rs.tar)"
            )
        ckpt = Path(checkpoint)
        if not ckpt.is_file():
            raise GraspPlanningError(f"graspnet checkpoint not found: {ckpt}")
        torch = self._torch
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise GraspPlanningError(
                "the graspnet planner needs a CUDA GPU (its point ops are CUDA-only)"
            )
        # Hyper-parameters of the released checkpoints (graspnet-baseline demo).
        net = GraspNet(
            input_feature_dim=0,
            num_view=300,
            num_angle=12,
            num_depth=4,
            cylinder_radius=0.05,
            hmin=-0.02,
            hmax_list=[0.01, 0.02, 0.03, 0.04],
            is_training=False,
        )
        state = torch.load(str(ckpt), map_location=device)
        net.load_state_dict(state["model_state_dict"] if "model_state_dict" in state else state)
        net.to(device)
        net.eval()
        self._net, self._decode = net, pred_decode
        self.device = device
        self.num_points = int(num_points)
        self.collision_thresh = collision_thresh
        self.collision_voxel = collision_voxel
        self.approach_dist = approach_dist
        self.object_radius = object_radius
        self.scene_crop_margin = scene_crop_margin

    def plan(
        self,
        object_points_cam: NDArray[np.float64],
        scene_points_cam: NDArray[np.float64],
        *,
        rng: np.random.Generator | None = None,
        approach_hint_cam: NDArray[np.float64] | None = None,
        gravity_cam: NDArray[np.float64] | None = None,
    ) -> GraspSet:
        """See the GraspPlanner protocol; ``approach_hint_cam``/``gravity_cam`` are unused (the
        network learned its own prior; post-processing applies the top-down preference)."""
        from scipy.spatial import cKDTree

        rng = np.random.default_rng(0) if rng is None else rng
        obj = check_points(object_points_cam, "object_points_cam", allow_empty=True)
        scene = check_points(scene_points_cam, "scene_points_cam", allow_empty=True)
        if obj.shape[0] < 20:
            return GraspSet.empty(f"too_few_points: {obj.shape[0]} object points (need >= 20)")
        lo = obj.min(axis=0) - self.scene_crop_margin
        hi = obj.max(axis=0) + self.scene_crop_margin
        near = scene[np.all((scene >= lo) & (scene <= hi), axis=1)] if scene.shape[0] else scene
        cloud = np.concatenate([obj, near]).astype(np.float32)
        replace = cloud.shape[0] < self.num_points
        sample = cloud[rng.choice(cloud.shape[0], self.num_points, replace=replace)]
        torch = self._torch
        with torch.no_grad():
            end_points = {"point_clouds": torch.from_numpy(sample[None]).to(self.device)}
            end_points = self._net(end_points)
            preds = self._decode(end_points)
        rows = preds[0].detach().cpu().numpy().astype(np.float64).reshape(-1, GRASP_ROW_SIZE)
        if rows.shape[0] == 0:
            return GraspSet.empty("graspnet returned no grasps")
        gg = self._grasp_group(rows)
        detector = self._detector_cls(cloud.astype(np.float64), voxel_size=self.collision_voxel)
        colliding = np.asarray(
            detector.detect(
                gg, approach_dist=self.approach_dist, collision_thresh=self.collision_thresh
            )
        )
        rows = rows[~colliding]
        if rows.shape[0] == 0:
            return GraspSet.empty(
                "all_colliding: graspnet's collision detector rejected every grasp"
            )
        dist, _ = cKDTree(obj).query(rows[:, 13:16])
        rows = rows[dist <= self.object_radius]
        if rows.shape[0] == 0:
            return GraspSet.empty(f"no graspnet grasp within {self.object_radius} m of the object")
        gg = self._grasp_group(rows)
        gg = gg.nms()
        gg = gg.sort_by_score()
        return GraspSet(np.asarray(gg.grasp_group_array, dtype=np.float64), frame="cam")

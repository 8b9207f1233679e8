"""Conversion of multi-view model outputs (VGGT, Depth Anything 3) to :class:`Reconstruction`.

Both models return, per view, depth along the camera z axis, a confidence, OpenCV
camera-from-world extrinsics ``[R | t]`` (3 x 4) and pinhole intrinsics on the model grid. The
word "extrinsic" stops here: the result carries ``T_cam_model`` with the first view's camera as the
model frame. Numpy only, so the conversion is testable without the models.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from graspview.perception.base import ModelOutputError, Reconstruction

PATCH_SIZE = 14  # ViT patch of both VGGT and Depth Anything 3: grid sides are multiples of it


def homogeneous_extrinsics(extrinsics: NDArray) -> NDArray[np.float64]:
    """(S, 3, 4) or (S, 4, 4) camera-from-world matrices -> (S, 4, 4) float64."""
    ext = np.asarray(extrinsics, dtype=np.float64)
    if ext.ndim != 3 or ext.shape[1:] not in ((3, 4), (4, 4)):
        raise ModelOutputError(
            f"extrinsics must have shape (S, 3, 4) or (S, 4, 4), got {ext.shape}"
        )
    out = np.tile(np.eye(4), (ext.shape[0], 1, 1))
    out[:, :3, :] = ext[:, :3, :]
    return out


def anchor_to_first_view(T_cam_world: NDArray[np.float64]) -> NDArray[np.float64]:
    """Re-express camera-from-world poses with the first camera as the world: ``T_cam_model``.

    Models anchor on the first view only approximately (Depth Anything 3's camera head and VGGT's
    predict it like any other); making ``T_cam_model[0]`` exactly the identity is the VGGT
    semantics the rest of the pipeline assumes. ``T_cam_s_model = T_cam_s_world @ T_world_cam_0``.
    """
    T_world_cam0 = np.linalg.inv(T_cam_world[0])
    return np.einsum("sij,jk->sik", T_cam_world, T_world_cam0)


def unproject_to_model(
    depth: NDArray, K: NDArray[np.float64], T_cam_model: NDArray[np.float64]
) -> NDArray[np.float32]:
    """(S, H, W) z-depth, (S, 3, 3) intrinsics and poses -> (S, H, W, 3) model-frame points."""
    S, H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    out = np.empty((S, H, W, 3), dtype=np.float32)
    for s in range(S):
        fx, fy, cx, cy = K[s, 0, 0], K[s, 1, 1], K[s, 0, 2], K[s, 1, 2]
        z = depth[s].astype(np.float64)
        # Pixel centres sit at integer coordinates, the convention of both models' intrinsics.
        p_cam = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1)
        T_model_cam = np.linalg.inv(T_cam_model[s])
        p_model = p_cam @ T_model_cam[:3, :3].T + T_model_cam[:3, 3]
        out[s] = p_model.astype(np.float32)
    return out


def reconstruction_from_camera_outputs(
    depth: NDArray,
    confidence: NDArray,
    extrinsics: NDArray,
    intrinsics: NDArray,
    input_hw: tuple[int, int],
    source: str,
    input_to_grid: NDArray[np.float64] | None = None,
    is_metric: bool = False,
) -> Reconstruction:
    """Build a validated Reconstruction from per-view depth, confidence and cameras.

    depth, confidence: (S, H, W); extrinsics: (S, 3|4, 4) OpenCV camera-from-world; intrinsics:
    (S, 3, 3) in grid pixels. Points are unprojected from depth and the cameras (VGGT's authors
    report this more accurate than its point head) and expressed in the first view's frame.
    """
    depth = np.asarray(depth, dtype=np.float32)
    confidence = np.asarray(confidence, dtype=np.float32)
    K = np.asarray(intrinsics, dtype=np.float64)
    if depth.ndim != 3:
        raise ModelOutputError(f"depth must have shape (S, H, W), got {depth.shape}")
    if confidence.shape != depth.shape:
        raise ModelOutputError(f"confidence shape {confidence.shape} != depth shape {depth.shape}")
    S, H, W = depth.shape
    if K.shape != (S, 3, 3):
        raise ModelOutputError(f"intrinsics must have shape {(S, 3, 3)}, got {K.shape}")
    T_cam_world = homogeneous_extrinsics(extrinsics)
    if T_cam_world.shape[0] != S:
        raise ModelOutputError(f"{T_cam_world.shape[0]} extrinsics for {S} depth maps")
    for name, arr in (("depth", depth), ("confidence", confidence), ("extrinsics", T_cam_world)):
        if not np.all(np.isfinite(arr)):
            raise ModelOutputError(f"{source} returned non-finite {name}")
    if (
        not np.all(np.isfinite(K))
        or np.any(np.abs(K[:, 0, 0]) < 1e-9)
        or np.any(np.abs(K[:, 1, 1]) < 1e-9)
    ):
        raise ModelOutputError(f"{source} returned unusable intrinsics (non-finite or zero focal)")
    T_cam_model = anchor_to_first_view(T_cam_world)
    points_model = unproject_to_model(depth, K, T_cam_model)
    return Reconstruction(
        depth=depth,
        confidence=confidence,
        points_model=points_model,
        T_cam_model=T_cam_model,
        K=K,
        grid_hw=(H, W),
        input_hw=(int(input_hw[0]), int(input_hw[1])),
        is_metric=is_metric,
        source=source,
        input_to_grid=input_to_grid,
    ).validate()


def resize_affine(input_hw: tuple[int, int], resized_hw: tuple[int, int]) -> NDArray[np.float64]:
    """3x3 map of pixel coordinates under a plain resize (pixel-centre convention)."""
    sy = resized_hw[0] / input_hw[0]
    sx = resized_hw[1] / input_hw[1]
    # Pixel centres: u' + 0.5 = sx (u + 0.5).
    return np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])

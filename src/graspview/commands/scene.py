"""``graspview scene``: generate one seeded simulated scene and write its images and record."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from graspview.errors import UsageError
from graspview.sim.scene import colour_segmentation, make_scene

#: Everything ``scene_command`` writes into ``--out``.
SCENE_OUTPUTS: tuple[str, ...] = ("rgb.png", "seg.png", "depth.png", "scene.json")


def scene_command(
    target: str,
    occlusion: str,
    distance: float,
    seed: int,
    out: Path,
    *,
    textured: bool = True,
) -> int:
    """CLI body of ``graspview scene --target T --occlusion L --distance D --seed S --out DIR``.

    Writes rgb.png, seg.png (colour-coded object indices), depth.png (uint16 millimetres from the
    D455-like depth sensor model, 0 = invalid) and scene.json. Returns the exit status.
    """
    from PIL import Image

    from graspview.outputs import StagedOutput, check_output_dir
    from graspview.sim.sensors import D455DepthModel

    check_output_dir(out)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise UsageError(f"--seed must be a whole number >= 0, got {seed!r}")
    scene = make_scene(target, occlusion, distance, seed, textured=textured)
    try:
        sensor = D455DepthModel()
        scene.robot.depth_sensor = sensor
        obs = scene.robot.capture()
        out = Path(out)
        if obs.truth is None or obs.depth is None:
            raise RuntimeError("SimRobot.capture() returned no ground truth or no sensor depth")
        staged = StagedOutput(out, SCENE_OUTPUTS)
        with staged as stage:
            Image.fromarray(obs.rgb).save(stage / "rgb.png")
            Image.fromarray(colour_segmentation(obs.truth.segmentation)).save(stage / "seg.png")
            depth_mm = np.clip(np.round(obs.depth * 1000.0), 0, 65535).astype(np.uint16)
            Image.fromarray(depth_mm).save(stage / "depth.png")
            record = scene.to_dict()
            record["depth_png"] = {"unit": "mm", "invalid": 0, "model": obs.depth_model}
            (stage / "scene.json").write_text(json.dumps(record, indent=2))
            staged.commit()
        print(
            f"scene: {scene.target} {scene.occlusion} at {scene.distance_m} m, visible fraction "
            f"{scene.visible_fraction:.3f}, {len(scene.objects)} objects -> {out}"
        )
    finally:
        scene.world.close()
    return 0

"""MuJoCo simulated workcell: world assembly, objects, scenes, sensor models, physics judging.

Importing this package picks a headless OpenGL backend when none is configured and no display is
present (``MUJOCO_GL=egl``), because MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first
imported. Nothing heavy is imported here.
"""

from __future__ import annotations

import os

if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

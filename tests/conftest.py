"""Test-wide settings: headless MuJoCo rendering and an offline Hugging Face hub."""

from __future__ import annotations

import os

# Set before any test imports mujoco: EGL (Mesa llvmpipe) renders headless on a CPU.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
# Nothing may download weights: adapters are tested on tiny local models only.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

"""Backends of the grasping stage, registered by name (see graspview.registry)."""

from __future__ import annotations

from graspview.registry import register

_ = register

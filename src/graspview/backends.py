"""The catalogue of built-in backends. Imported lazily by :mod:`graspview.registry`.

Each stage keeps its entries in its own ``catalog`` module; importing them registers the
backends without importing any backend's heavy dependencies.
"""

from __future__ import annotations

import graspview.active.catalog
import graspview.grasping.catalog
import graspview.perception.catalog
import graspview.perception.catalog_sim  # noqa: F401

"""Adapters over real perception models (SAM 2, OWLv2, Grounding DINO, Depth Anything 3, VGGT).

Each module imports torch / transformers / the model package lazily, inside functions, and loads
weights only from a ``model_path`` the user gives.
"""

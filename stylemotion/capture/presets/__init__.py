"""Joint-name presets (BVH) and marker-set mappings (C3D), as TOML data files.

``bvh_*.toml``: [joints] common joint -> source joint name, or a list of candidates
(the first one present wins); "Name/end" is that joint's End Site.
``c3d_*.toml``: [joints] common joint -> a recipe on marker labels (see c3d.py).
"""

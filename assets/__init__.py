"""URDFs and meshes of the forklift, the EPAL pallet and the warehouse (built by scripts/build_assets.py)."""

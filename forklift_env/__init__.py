"""forklift-env: a pybullet forklift that picks up EPAL pallets and delivers them."""

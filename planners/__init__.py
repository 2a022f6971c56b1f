"""Geometry, rasterisation, FFT C-space, grasp synthesis and curve planning (no simulator)."""

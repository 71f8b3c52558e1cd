"""Geometry: rotations, projection and distortion, triangulation, Procrustes, rotation averaging,
point sampling.

Pure torch (and roma); no I/O. Import the submodules:
``from mvhmr_logs.geometry import rotations, projection, triangulation, procrustes, averaging, sampling``.
"""

"""Layer 0, geometry: poses, point clouds, cameras and object ranges.

Poses (:mod:`.pose`), point clouds (:mod:`.pointcloud`), pinhole cameras (:mod:`.camera`) and
the object ranges a scene may take (:mod:`.workspace`).

Pure numpy/scipy; imports nothing of the package but :mod:`demogen_gym.exceptions`.
"""

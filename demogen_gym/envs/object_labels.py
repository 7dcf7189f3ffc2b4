"""First-frame object labels of a real camera image, from 2-D masks or 3-D boxes.

DemoGen segments each object once, in the first frame of a real demonstration. These
functions turn what an operator or a segmenter gives — per object a ``(H, W)`` bool mask,
or an axis-aligned world box — into the ``(H, W)`` int32 label image of the sim envs
(label k for ``object_names[k - 1]``, 0 for everything else), checking names and shapes
first so that nothing is half-labelled.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.exceptions import UnknownObjectError
from demogen_gym.geometry.camera import backproject
from demogen_gym.geometry.pointcloud import Bounds

__all__ = [
    "ObjectBoxes",
    "ObjectMasks",
    "as_bounds",
    "check_boxes",
    "check_names",
    "labels_from_boxes",
    "labels_from_masks",
    "labels_from_prompts",
]

ObjectMasks = Mapping[str, ArrayLike]
"""``{name: (H, W) bool}``: each object's pixels."""
ObjectBoxes = Mapping[str, Bounds | tuple[Sequence[float], Sequence[float]]]
"""``{name: (low xyz, high xyz)}``: a world box around each object."""


def as_bounds(value: Any, what: str) -> Bounds:
    """``value`` as :class:`~demogen_gym.geometry.pointcloud.Bounds`; ``what`` names it in the error.

    Raises:
        ValueError: ``value`` is neither a Bounds nor a ``(low, high)`` pair of 3-vectors.
    """
    if isinstance(value, Bounds):
        return value
    try:
        low, high = value
        return Bounds(tuple(float(x) for x in low), tuple(float(x) for x in high))
    except (TypeError, ValueError) as err:
        raise ValueError(f"{what} must be a Bounds or a (low xyz, high xyz) pair, got {value!r} ({err})") from None


def check_names(given: Mapping[str, Any], object_names: Sequence[str], what: str) -> None:
    """Raise unless ``given`` has exactly one entry per object.

    Raises:
        UnknownObjectError: a name that is not one of ``object_names``.
        ValueError: an object without an entry.
    """
    unknown = sorted(set(given) - set(object_names))
    if unknown:
        raise UnknownObjectError(f"{what}: unknown object {unknown[0]!r}; object_names are {list(object_names)}")
    missing = [n for n in object_names if n not in given]
    if missing:
        raise ValueError(f"{what}: missing for objects {missing}; every object needs one")


def check_boxes(boxes: Any, object_names: Sequence[str]) -> dict[str, Bounds]:
    """Validated ``{name: Bounds}`` from an :data:`ObjectBoxes` mapping (one box per object)."""
    if not isinstance(boxes, Mapping):
        raise ValueError(f"boxes must map object names to (low, high) boxes, got {type(boxes).__name__}")
    check_names(boxes, object_names, "boxes")
    return {name: as_bounds(boxes[name], f"box of {name!r}") for name in object_names}


def labels_from_masks(masks: Any, object_names: Sequence[str], image_size: tuple[int, int]) -> NDArray[np.int32]:
    """The label image of per-object masks; where masks overlap the later object wins.

    Args:
        masks: ``{name: (H, W) bool}``, one per object.
        object_names: the objects in label order.
        image_size: ``(width, height)`` of the image.
    """
    if not isinstance(masks, Mapping):
        raise ValueError(f"masks must map object names to (H, W) bool arrays, got {type(masks).__name__}")
    check_names(masks, object_names, "masks")
    width, height = image_size
    labels = np.zeros((height, width), np.int32)
    for k, name in enumerate(object_names, start=1):
        mask = np.asarray(masks[name])
        if mask.shape != (height, width):
            raise ValueError(f"mask of {name!r} is {mask.shape}, expected the image's (H, W) = {(height, width)}")
        labels[mask.astype(bool)] = k
    return labels


def labels_from_boxes(
    depth: NDArray[np.float32],
    intrinsics: NDArray[np.float64],
    extrinsics: NDArray[np.float64],
    boxes: Mapping[str, Bounds],
    object_names: Sequence[str],
) -> NDArray[np.int32]:
    """The label image of the depth pixels whose world points fall in each object's box.

    Args:
        depth: ``(H, W)`` metres, holes already at ``MAX_DEPTH``.
        intrinsics: 3x3 K of the depth image.
        extrinsics: 4x4 world-from-camera (OpenCV axes).
        boxes: ``{name: Bounds}`` (see :func:`check_boxes`).
        object_names: the objects in label order; a later object's box wins where boxes overlap.
    """
    # Pixels without a surface back-project MAX_DEPTH away, outside any table-top box, and
    # BackprojectDepth masks them anyway: no validity test is needed here.
    points = backproject(depth, intrinsics, extrinsics)
    labels = np.zeros(depth.size, np.int32)
    for k, name in enumerate(object_names, start=1):
        labels[boxes[name].contains(points)] = k
    return labels.reshape(depth.shape)


PLANE_DISTANCE = 0.006
"""RANSAC inlier distance (m) of the table plane: sensor noise at 1 m is a few mm."""
CLUSTER_JUMP = 0.04
"""Neighbouring pixels whose world points lie farther apart than this (m) are not one surface."""
TABLE_SPAN = 0.8
"""A plane is the table only if it spans this fraction of the scene's x and y extent."""
PROMPT_REACH = 0.05
"""How far (m) a prompt may lie from its object's nearest point (a click on the object, not beside it)."""
TABLE_MARGIN = 0.05
"""How far (m) below ``region`` the labelled scene reaches, so that the table top lies in it.

A region that starts at (or just above) the table cuts it away or leaves a ragged part of it;
then a flat object's floor or top face (BoxLid's box floor at 9 mm) is the scene's lowest plane
and is removed as if it were the table."""


def surface_clusters(points: NDArray[np.float64], valid: NDArray[np.bool_], jump: float = CLUSTER_JUMP) -> NDArray:
    """Connected surfaces of a depth image: ``(H, W)`` cluster ids (-1 where not ``valid``).

    Two 4-neighbour pixels are joined when both are valid and their world points lie within
    ``jump``: a depth image's own adjacency, which keeps a small object's few pixels together
    where a density-based clustering of the sparse points would call them noise.

    Args:
        points: ``(H, W, 3)`` world points of the pixels.
        valid: ``(H, W)`` which pixels take part.
        jump: the largest gap (m) within one surface.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    h, w = valid.shape
    index = np.arange(h * w).reshape(h, w)
    rows, cols = [], []
    for a, b in ((np.s_[:, :-1], np.s_[:, 1:]), (np.s_[:-1, :], np.s_[1:, :])):
        near = valid[a] & valid[b] & (np.linalg.norm(points[a] - points[b], axis=-1) <= jump)
        rows.append(index[a][near])
        cols.append(index[b][near])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(h * w, h * w))
    _, ids = connected_components(graph, directed=False)
    return np.where(valid, ids.reshape(h, w), -1)


def labels_from_prompts(
    depth: NDArray[np.float32],
    intrinsics: NDArray[np.float64],
    extrinsics: NDArray[np.float64],
    prompts: Mapping[str, ArrayLike],
    object_names: Sequence[str],
    region: Bounds,
) -> NDArray[np.int32]:
    """Label the first frame from one 3-D point per object: table plane removed, the rest clustered.

    What a user gives is one point on each object (a click in the image, back-projected), or one
    on each of its visible parts where they do not touch (a handle seen apart from its body);
    the pixels of the surfaces they land on are the object. Steps: the pixels' world points inside
    ``region`` with :data:`TABLE_MARGIN` below it (so that the table lies in the scene); the table
    removed (RANSAC plane, open3d's ``segment_plane``, removed only if horizontal, at the bottom of
    the scene and spanning it); the rest split into connected surfaces (:func:`surface_clusters`);
    each prompt given the surface with the point nearest to it. Labels are kept inside ``region``.

    Args:
        depth: ``(H, W)`` metres, holes at ``MAX_DEPTH``.
        intrinsics: 3x3 K.
        extrinsics: 4x4 world-from-camera.
        prompts: ``{name: xyz}`` or ``{name: (N, 3) points}``: one point on each object, or one
            on each of its parts.
        object_names: the objects in label order.
        region: the world box the objects lie in (points outside are never an object).

    Raises:
        UnknownObjectError / ValueError: prompts that do not name exactly the objects.
        ValueError: a prompt farther than :data:`PROMPT_REACH` from every object point, or two
            prompts on one surface (the objects touch: give boxes or masks instead).
    """
    import open3d as o3d  # deferred: open3d takes ~0.5 s to import

    check_names(prompts, object_names, "prompts")
    points = backproject(depth, intrinsics, extrinsics)
    in_region = region.contains(points)
    scene = Bounds((region.low[0], region.low[1], region.low[2] - TABLE_MARGIN), tuple(region.high))
    valid = scene.contains(points)
    inside = np.flatnonzero(valid)
    if inside.size < 3:
        raise ValueError(f"only {inside.size} depth points lie in the region {region}: is the camera pose right?")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[inside].astype(np.float64)))
    o3d.utility.random.seed(0)  # RANSAC draws at random: the same frame must give the same labels
    model, plane = pcd.segment_plane(distance_threshold=PLANE_DISTANCE, ransac_n=3, num_iterations=500)
    # The table is a horizontal plane at the bottom of the scene that spans it; a region that crops the table
    # away leaves an object's floor or top face as the best plane, which is kept.
    xyz = points[inside]
    normal = np.asarray(model[:3]) / np.linalg.norm(model[:3])
    span = np.ptp(xyz[plane, :2], axis=0) / np.maximum(np.ptp(xyz[:, :2], axis=0), 1e-9) if len(plane) else (0, 0)
    at_bottom = np.median(xyz[plane, 2]) <= np.quantile(xyz[:, 2], 0.1) + PLANE_DISTANCE if len(plane) else False
    if abs(normal[2]) > 0.95 and at_bottom and min(span) >= TABLE_SPAN:
        valid[inside[plane]] = False
    clusters = surface_clusters(points.reshape(*depth.shape, 3), valid.reshape(depth.shape)).reshape(-1)
    pixels = np.flatnonzero(clusters >= 0)
    xyz = points[pixels]
    labels = np.zeros(depth.size, np.int32)
    taken: dict[int, str] = {}
    for k, name in enumerate(object_names, start=1):
        given = np.asarray(prompts[name], np.float64)
        if given.shape not in ((3,),) and (given.ndim != 2 or given.shape[1:] != (3,) or not len(given)):
            raise ValueError(f"prompt for {name!r}: expected one xyz point or an (N, 3) array, got shape {given.shape}")
        if not np.isfinite(given).all():
            raise ValueError(f"prompt for {name!r}: {given.round(3).tolist()} is not finite")
        if not len(xyz):
            raise ValueError(f"prompt for {name!r}: no object points left once the table plane is removed")
        for prompt in given.reshape(-1, 3):
            d = np.linalg.norm(xyz - prompt, axis=1)
            nearest = int(np.argmin(d))
            if d[nearest] > PROMPT_REACH:
                raise ValueError(
                    f"prompt for {name!r} at {prompt.round(3).tolist()} lies {d[nearest] * 100:.1f} cm from every "
                    f"object point (at most {PROMPT_REACH * 100:g} cm): click on the object"
                )
            cluster = int(clusters[pixels[nearest]])
            if taken.get(cluster, name) != name:
                raise ValueError(
                    f"prompts for {taken[cluster]!r} and {name!r} land on one surface (the objects touch): "
                    "give boxes or masks for this frame"
                )
            taken[cluster] = name
            labels[(clusters == cluster) & in_region] = k
    return labels.reshape(depth.shape)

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

from demogen_gym.camera import backproject
from demogen_gym.exceptions import UnknownObjectError
from demogen_gym.pointcloud import Bounds

__all__ = [
    "ObjectBoxes",
    "ObjectMasks",
    "as_bounds",
    "check_boxes",
    "check_names",
    "labels_from_boxes",
    "labels_from_masks",
]

ObjectMasks = Mapping[str, ArrayLike]
"""``{name: (H, W) bool}``: each object's pixels."""
ObjectBoxes = Mapping[str, Bounds | tuple[Sequence[float], Sequence[float]]]
"""``{name: (low xyz, high xyz)}``: a world box around each object."""


def as_bounds(value: Any, what: str) -> Bounds:
    """``value`` as :class:`~demogen_gym.pointcloud.Bounds`; ``what`` names it in the error.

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

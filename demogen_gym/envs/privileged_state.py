"""The simulator state a scripted expert may read, as typed records.

``env.unwrapped.privileged_state()`` returns a :class:`PrivilegedState` — the object
poses, the EE pose and the gripper opening every backend measures — or, for a task that
needs more (a drawer's handle, a faucet's hinge), the subclass its task record names as
``state_type`` with those fields added. Experts read fields by name (``state.ee_pose``);
a field's name is its data key (``keys.STATE_EE_POSE == "ee_pose"``), and the records are
also read-only mappings (``state[keys.STATE_EE_POSE]``) for code written against the dicts
they replace.

Example:
    >>> import numpy as np
    >>> s = PrivilegedState({"cube": np.zeros(7)}, np.array([0, 0.6, 0.2, 1, 0, 0, 0]), 1.0)
    >>> s.gripper_opening, s["gripper_opening"], sorted(s)
    (1.0, 1.0, ['ee_pose', 'gripper_opening', 'object_poses'])
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["PrivilegedState"]


@dataclass(frozen=True, eq=False)
class PrivilegedState(Mapping[str, Any]):
    """What every backend measures for its experts; task subclasses add fields.

    Attributes:
        object_poses: ``{name: 7-vector}`` world pose of each object's reference body.
        ee_pose: the EE pose 7-vector ``(x, y, z, qw, qx, qy, qz)``.
        gripper_opening: 0 closed .. 1 fully open.
    """

    object_poses: Mapping[str, NDArray[np.float64]]
    ee_pose: NDArray[np.float64]
    gripper_opening: float

    # eq=False: the fields hold arrays, whose == is elementwise; Mapping's __eq__ is not
    # wanted either, so identity equality is restored.
    __eq__ = object.__eq__
    __hash__ = object.__hash__

    def __getitem__(self, key: str) -> Any:
        if key not in self._field_names():
            raise KeyError(f"{type(self).__name__} has no field {key!r}; its fields are {list(self._field_names())}")
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._field_names())

    def __len__(self) -> int:
        return len(self._field_names())

    @classmethod
    def _field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

"""Turning a MetaWorld object that is fixed to the world (orientation extension, #14.1).

MetaWorld's resets place a world-fixed object (the button box, the nightstand, the faucet,
the toaster) by writing its body's position in the model and never its orientation;
a free object (a cube, the lid, the ring) takes its whole pose from its joint's ``qpos``,
which the tasks write already. :func:`turn_fixed_body` is the missing half for fixed ones.
What MetaWorld computed from the unturned object (its success target) each task corrects
where its success test depends on it: only FaucetOpen's does (the others compare heights,
or, DrawerClose, two points offset alike in the world frame, so the offsets cancel).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.geometry.pose import normalize_quat, quat_multiply, quat_to_matrix

__all__ = ["turn_fixed_body"]


def turn_fixed_body(mw: Any, body: str, quat: ArrayLike, nominal_quat: ArrayLike) -> NDArray[np.float64]:
    """Give the world-fixed ``body`` the world orientation ``quat`` after MetaWorld's reset.

    The model's orientation of a fixed body persists between episodes, so it is written
    on every reset (at yaw 0 too).

    Args:
        mw: the MetaWorld env.
        body: a body whose parent is the world.
        quat: its requested world orientation (w, x, y, z).
        nominal_quat: its orientation at yaw 0 (the task's ``ObjectRange.nominal_quat``).

    Returns:
        The 3x3 rotation from the nominal orientation to ``quat`` (a yaw about world z),
        for correcting what MetaWorld computed at the nominal one.
    """
    b = mw.model.body(body)
    if int(b.parentid[0]) != 0:
        raise ValueError(f"body {body!r} is not a child of the world; its model quat is not its world orientation")
    q = normalize_quat(quat)
    b.quat = q
    mujoco.mj_forward(mw.model, mw.data)
    nominal_inv = np.asarray(nominal_quat, dtype=np.float64) * np.array([1, -1, -1, -1])
    return quat_to_matrix(quat_multiply(q, nominal_inv))

"""Motion segments: SE(3) interpolation between poses, and OMPL RRT-Connect around obstacles.

A motion segment of a generated demo connects the last pose of one (transformed) skill
segment to the first pose of the next. Without obstacles the path is the SE(3)
interpolation — linear in position, slerp in orientation. With obstacles (points, boxes,
cylinders and cones of :mod:`~.obstacles` to keep a clearance from) the position path is
planned by OMPL's RRT-Connect in R^3, shortened, and resampled by arc length; orientation
is slerped along the arc length.

The clearance is kept by the EE point and by a **body**: points rigid with the EE (the
hand and fingers, and the objects it grasps, :func:`ee_body_points`), placed at every
planner state with the motion's start and end orientations and at every output frame
with that frame's orientation — so the fingers and a carried cube, not only the
fingertip centre, stay ``clearance`` away.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.exceptions import PlanningError
from demogen_gym.generation.obstacles import Box, Shape
from demogen_gym.geometry.pointcloud import Bounds, farthest_point_sample
from demogen_gym.geometry.pose import canonical_quat, normalize_quat, pose_to_matrix, quat_slerp

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

    from demogen_gym.generation.source import Segment, SourceDemo

__all__ = [
    "BoxObstacle",
    "Obstacles",
    "ee_body_points",
    "source_body_points",
    "PlanningError",
    "interpolate_poses",
    "interpolate_pose_vectors",
    "interpolate_pose_vectors_batch",
    "plan_rrt_connect",
    "path_clearance",
    "slerp_matrices",
]


BoxObstacle = Box
"""An axis-aligned box (world frame) to keep clear of (the :class:`~.obstacles.Box` shape)."""

BODY_POINTS = 64
"""Points of the EE body checked per planner state (farthest-point sampled: ~1 cm apart on a hand)."""


@dataclass(frozen=True)
class Obstacles:
    """What a motion must avoid, and by how much.

    Attributes:
        points: ``(M, 3)`` obstacle points (e.g. an obstacle's point cloud).
        boxes: shapes (boxes, cylinders, cones of :mod:`~.obstacles`; the name is the
            original one, when only boxes existed).
        clearance: minimum distance (m) of the EE point and the body from every point and shape.
        body: ``(B, 3)`` points rigid with the EE, in the EE frame (:func:`ee_body_points`),
            kept clear too. None: generation fills in the source's hand and grasped objects
            (:func:`source_body_points`); an empty array checks the EE point only.
        insert_points: fuse the shapes' visible points into the synthetic clouds
            (:func:`~.obstacles.fuse_obstacle_points`).
        crop: the point-cloud crop of the source's env, applied to the fused points.
    """

    points: NDArray[np.float64] | None = None
    boxes: tuple[Shape, ...] = ()
    clearance: float = 0.03
    body: NDArray[np.float64] | None = None
    insert_points: bool = False
    crop: Bounds | None = None

    @cached_property
    def _tree(self) -> cKDTree | None:
        # Built once: the planner asks for distances thousands of times per plan.
        from scipy.spatial import cKDTree  # on first use (start-up)

        return cKDTree(self.points) if self.points is not None and len(self.points) else None

    def distance(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Distance of each row of ``p`` ``(Q, 3)`` to the nearest obstacle."""
        p = np.atleast_2d(p)
        d = np.full(len(p), np.inf)
        if self._tree is not None:
            d = np.minimum(d, self._tree.query(p)[0])
        for shape in self.boxes:
            d = np.minimum(d, shape.distance(p))
        return d

    def pose_distance(self, poses: NDArray[np.float64]) -> NDArray[np.float64]:
        """Distance to the nearest obstacle of the EE point and body at each 4x4 pose ``(Q, 4, 4)``: ``(Q,)``."""
        poses = np.asarray(poses, float).reshape(-1, 4, 4)
        d = self.distance(poses[:, :3, 3])
        if self.body is not None and len(self.body):
            pts = np.einsum("qij,bj->qbi", poses[:, :3, :3], self.body) + poses[:, None, :3, 3]
            d = np.minimum(d, self.distance(pts.reshape(-1, 3)).reshape(len(poses), -1).min(axis=1))
        return d


def ee_body_points(
    cloud: NDArray[np.floating],
    labels: NDArray[np.integer],
    ee_poses: NDArray[np.floating],
    grasp_frames: Sequence[tuple[int, int]] = (),
    radius: float = 0.15,
    n: int = BODY_POINTS,
) -> NDArray[np.float64]:
    """The hand (and grasped objects) as ``(<= n, 3)`` points in the EE frame, from a source's first frame.

    Args:
        cloud: ``(N, >=3)`` the source's first cloud (world frame).
        labels: ``(N,)`` its labels (0 robot/other, k for object k - 1).
        ee_poses: ``(T, 7)`` the observed EE poses of the source.
        grasp_frames: ``(object index, frame)`` for each object the gripper closes on: its
            first-frame points join the body, placed relative to the EE at that frame (the
            object is still where it started when the fingers close).
        radius: robot points farther than this from the first frame's EE are not the hand.
        n: at most this many points (farthest point sampling keeps the extent).
    """
    xyz = np.asarray(cloud, float)[:, :3]
    labels = np.asarray(labels)

    def in_ee(points: NDArray[np.float64], frame: int) -> NDArray[np.float64]:
        T = pose_to_matrix(np.asarray(ee_poses[frame], float)[:7])
        return (points - T[:3, 3]) @ T[:3, :3]

    parts = []
    hand = xyz[(labels == 0) & (np.linalg.norm(xyz - np.asarray(ee_poses[0], float)[:3], axis=1) < radius)]
    if len(hand):
        parts.append(in_ee(hand, 0))
    for obj, frame in grasp_frames:
        parts.append(in_ee(xyz[labels == obj + 1], frame))
    if not parts:
        return np.zeros((0, 3))
    body = np.unique(np.concatenate(parts), axis=0)
    return body[farthest_point_sample(body, n)] if len(body) > n else body


def source_body_points(source: SourceDemo, segments: Sequence[Segment], lag: int = 0) -> NDArray[np.float64]:
    """:func:`ee_body_points` of a source: its hand, and every object a skill closes the gripper on.

    An object is grasped in a skill where the gripper command turns to closing (a skill that
    starts already closed, e.g. placing a held cube on another, grasps nothing new); it is
    placed relative to the observed EE ``lag`` frames after that command (the arm trails its
    commands), when the fingers have arrived around it.
    """
    closed = np.asarray(source.action_layout.closed(source.actions), bool)  # a gripper command > 0, or flexed fingers
    closes = np.flatnonzero(closed[1:] & ~closed[:-1]) + 1
    grasps = []
    for seg in segments:
        mine = closes[(closes >= seg.start) & (closes < seg.end)]
        if seg.kind == "skill" and len(mine):
            grasps.append((int(seg.obj), min(int(mine[0]) + lag, seg.end - 1)))
    ee = source.agent_pos[:, source.agent_pos_layout.pose_parts[0].slice]
    return ee_body_points(source.point_clouds[0], source.first_frame_labels, ee, grasps)


def interpolate_pose_vectors(start: ArrayLike, end: ArrayLike, alphas: ArrayLike) -> NDArray[np.float64]:
    """Pose 7-vectors ``(len(alphas), 7)`` between two poses: lerp position, slerp rotation.

    The generator's hot path (no matrix round trips); ``alpha`` 0 and 1 give the end poses.
    """
    start, end = np.asarray(start, float), np.asarray(end, float)
    alphas = np.asarray(alphas, float)
    out = np.empty((len(alphas), 7))
    out[:, :3] = (1 - alphas)[:, None] * start[:3] + alphas[:, None] * end[:3]
    out[:, 3:] = canonical_quat(quat_slerp(start[3:], end[3:], np.clip(alphas, 0.0, 1.0)))
    out[alphas == 0.0] = start
    out[alphas == 1.0] = end
    return out


def _slerp_batch(q0: NDArray[np.float64], q1: NDArray[np.float64], alphas: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`~demogen_gym.geometry.pose.quat_slerp` of ``M`` pairs ``(M, 4)`` at shared ``alphas``: ``(M, n, 4)``.

    The same operations in the same order as the one-pair version, so every row equals its
    one-pair result bit for bit (tested).
    """
    q0, q1 = normalize_quat(q0), normalize_quat(q1)
    a = np.asarray(alphas, float)[None, :, None]
    # np.dot per pair: the dot product must round exactly as quat_slerp's (a vectorised
    # sum may add the four products in another order); M dots cost microseconds.
    dot = np.array([float(np.dot(x, y)) for x, y in zip(q0, q1, strict=True)])
    flip = dot < 0.0
    q1 = np.where(flip[:, None], -q1, q1)
    dot = np.where(flip, -dot, dot)
    near = dot > 1.0 - 1e-12
    q0b, q1b = q0[:, None], q1[:, None]
    out = q0b + a * (q1b - q0b)
    far = ~near
    if far.any():
        theta = np.arccos(dot[far])[:, None, None]
        slerped = (np.sin((1 - a) * theta) * q0b[far] + np.sin(a * theta) * q1b[far]) / np.sin(theta)
        out[far] = slerped
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def interpolate_pose_vectors_batch(
    start: NDArray[np.float64], end: NDArray[np.float64], alphas: ArrayLike
) -> NDArray[np.float64]:
    """:func:`interpolate_pose_vectors` of ``M`` pose pairs ``(M, 7)`` at shared ``alphas``: ``(M, n, 7)``.

    One vectorised call for the same motion of many generated demos; each row is the
    one-pair result bit for bit.
    """
    start, end = np.asarray(start, float), np.asarray(end, float)
    alphas = np.asarray(alphas, float)
    out = np.empty((len(start), len(alphas), 7))
    out[..., :3] = (1 - alphas)[None, :, None] * start[:, None, :3] + alphas[None, :, None] * end[:, None, :3]
    out[..., 3:] = canonical_quat(_slerp_batch(start[:, 3:], end[:, 3:], np.clip(alphas, 0.0, 1.0)))
    out[:, alphas == 0.0] = start[:, None]
    out[:, alphas == 1.0] = end[:, None]
    return out


def interpolate_poses(start: ArrayLike, end: ArrayLike, alphas: ArrayLike) -> NDArray[np.float64]:
    """Poses ``(len(alphas), 4, 4)`` between two 4x4 poses: lerp position, slerp rotation.

    ``alpha = 0`` gives ``start`` and ``alpha = 1`` gives ``end`` exactly.
    """
    start, end = np.asarray(start, float), np.asarray(end, float)
    alphas = np.asarray(alphas, float)
    out = np.tile(np.eye(4), (len(alphas), 1, 1))
    out[:, :3, :3] = slerp_matrices(start[:3, :3], end[:3, :3], np.clip(alphas, 0.0, 1.0))
    out[:, :3, 3] = (1 - alphas)[:, None] * start[:3, 3] + alphas[:, None] * end[:3, 3]
    # Slerp rounds; the end points must be the neighbouring skill poses bit for bit.
    out[alphas == 0.0] = start
    out[alphas == 1.0] = end
    return out


def slerp_matrices(
    R0: NDArray[np.float64], R1: NDArray[np.float64], alphas: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Rotations ``(len(alphas), 3, 3)`` on the geodesic from ``R0`` to ``R1``.

    Same result as scipy's ``Slerp`` (tested), computed as ``R0 · exp(alpha · log(R0^T R1))``
    with one rotation-vector conversion: scipy's Slerp costs ~0.3 ms to build, which is the
    whole per-trajectory budget of the generator.
    """
    from scipy.spatial.transform import Rotation  # on first use (start-up)

    rel = Rotation.from_matrix(R0.T @ R1).as_rotvec()
    return R0 @ Rotation.from_rotvec(alphas[:, None] * rel).as_matrix()


def path_clearance(positions: ArrayLike, obstacles: Obstacles, rotations: ArrayLike | None = None) -> float:
    """Smallest obstacle distance along a polyline, checked every 5 mm.

    With ``rotations`` ``(n, 3, 3)`` (the EE orientation at each vertex) the obstacles'
    body is checked too, with the orientation of each segment's start vertex.
    """
    pts = np.asarray(positions, float)
    rots = None if rotations is None or obstacles.body is None else np.asarray(rotations, float)
    dense, dense_rot = [pts[:1]], [] if rots is None else [rots[:1]]
    for k, (a, b) in enumerate(zip(pts[:-1], pts[1:], strict=True)):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.005)) + 1)
        dense.append(a + np.linspace(0, 1, n)[1:, None] * (b - a))
        if rots is not None:
            dense_rot.append(np.broadcast_to(rots[k], (n - 1, 3, 3)))
    if rots is None:
        return float(obstacles.distance(np.concatenate(dense)).min())
    poses = np.tile(np.eye(4), (sum(len(x) for x in dense), 1, 1))
    poses[:, :3, 3] = np.concatenate(dense)
    poses[:, :3, :3] = np.concatenate(dense_rot)
    return float(obstacles.pose_distance(poses).min())


def plan_rrt_connect(
    start: ArrayLike,
    end: ArrayLike,
    alphas: ArrayLike,
    obstacles: Obstacles,
    bounds: tuple[Sequence[float], Sequence[float]],
    seed: int = 0,
    timeout: float = 1.0,
) -> NDArray[np.float64]:
    """Collision-free poses between two 4x4 poses, sampled at arc-length fractions ``alphas``.

    Args:
        start: 4x4 start pose (its position must be collision-free).
        end: 4x4 goal pose.
        alphas: fractions of the path length at which to return poses.
        obstacles: what to avoid and the clearance.
        bounds: ``(low, high)`` of the position search space.
        seed: OMPL's random seed (plans are deterministic under a seed).
        timeout: planning time limit (s).

    Raises:
        PlanningError: if an end point violates the clearance or no path is found.
    """
    start, end = np.asarray(start, float), np.asarray(end, float)
    for name, pose in (("start", start), ("goal", end)):
        if obstacles.pose_distance(pose)[0] < obstacles.clearance:
            what = "" if obstacles.body is None else " (EE point or hand/held-object body)"
            raise PlanningError(
                f"motion {name} {np.round(pose[:3, 3], 4).tolist()}{what} is within the clearance "
                f"{obstacles.clearance} m of an obstacle"
            )
    direct = interpolate_poses(start, end, np.linspace(0, 1, 50))
    if path_clearance(direct[:, :3, 3], obstacles, direct[:, :3, :3]) >= obstacles.clearance:
        return interpolate_poses(start, end, alphas)

    alphas = np.asarray(alphas, float)
    ends = np.stack([start[:3, 3], end[:3, 3]])
    # The frames are straight lines apart: a path that is clear only at its vertices can
    # cut a corner between two frames. Plan with a growing margin until the frames' own
    # polyline keeps the clearance.
    for margin in (1.0, 1.25, 1.5, 2.0):
        way = _rrt_connect_positions(
            ends, obstacles, obstacles.clearance * margin, bounds, seed, timeout, (start[:3, :3], end[:3, :3])
        )
        seg = np.linalg.norm(np.diff(way, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)]) / max(seg.sum(), 1e-12)
        out = interpolate_poses(start, end, alphas)
        out[:, :3, 3] = np.stack([np.interp(alphas, s, way[:, i]) for i in range(3)], axis=1)
        frames = np.concatenate([start[None], out, end[None]])
        if path_clearance(frames[:, :3, 3], obstacles, frames[:, :3, :3]) >= obstacles.clearance:
            return out
    raise PlanningError(
        f"RRT-Connect found no path from {start[:3, 3].round(3).tolist()} to {end[:3, 3].round(3).tolist()} "
        f"whose {len(alphas)} frames keep {obstacles.clearance} m from the obstacles"
    )


def _rrt_connect_positions(
    ends: NDArray[np.float64],
    obstacles: Obstacles,
    clearance: float,
    bounds: tuple[Sequence[float], Sequence[float]],
    seed: int,
    timeout: float,
    orientations: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> NDArray[np.float64]:
    """Waypoints ``(W, 3)`` of a shortened RRT-Connect path between two positions.

    A state is valid when the EE point and the obstacles' body (with each of
    ``orientations``, the motion's end rotations, which it slerps between) keep ``clearance``.
    """
    import ompl.base as ob
    import ompl.geometric as og
    import ompl.util as ou

    # OMPL reports re-seeding as an error once sampling has started; the seed still
    # applies to planners created afterwards, which is what determinism needs.
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(int(seed) + 1)  # OMPL rejects seed 0
    ou.setLogLevel(ou.LOG_WARN)
    space = ob.RealVectorStateSpace(3)
    rv = ob.RealVectorBounds(3)
    for i in range(3):
        rv.setLow(i, float(bounds[0][i]))
        rv.setHigh(i, float(bounds[1][i]))
    space.setBounds(rv)
    setup = og.SimpleSetup(space)
    if obstacles.body is None or orientations is None:
        setup.setStateValidityChecker(
            lambda st: bool(obstacles.distance(np.array([[st[0], st[1], st[2]]]))[0] >= clearance)
        )
    else:
        # The body under both end orientations, as one point set relative to the EE position.
        body = np.concatenate([obstacles.body @ R.T for R in orientations] + [np.zeros((1, 3))])
        setup.setStateValidityChecker(
            lambda st: bool(obstacles.distance(body + np.array([st[0], st[1], st[2]])).min() >= clearance)
        )
    setup.getSpaceInformation().setStateValidityCheckingResolution(0.002)
    a, b = space.allocState(), space.allocState()
    for i in range(3):
        a[i], b[i] = float(ends[0, i]), float(ends[1, i])
    setup.setStartAndGoalStates(a, b)
    setup.setPlanner(og.RRTConnect(setup.getSpaceInformation()))
    if not setup.solve(timeout) or not setup.haveExactSolutionPath():
        raise PlanningError(
            f"RRT-Connect found no path from {ends[0].round(3).tolist()} to {ends[1].round(3).tolist()}"
        )
    setup.simplifySolution(timeout)
    path = setup.getSolutionPath()
    return np.array([[path.getState(i)[j] for j in range(3)] for i in range(path.getStateCount())])

"""Observation synthesis: proprio and point clouds of a generated demo, without a simulator.

Proprio follows the EE's change: with source target ``A_t`` and adapted target ``Â_t``,
the observed EE pose ``o_t`` becomes ``Â_t · A_t^-1 · o_t``; the gripper opening is kept.

That formula (the paper's) assumes the arm is where it was sent. An arm that trails its
targets (MetaWorld's mocap-welded Sawyer by ~5 control steps, robosuite's Panda under our
IK by ~3) observes at frame ``t`` a blend of the recent targets; keeping that offset in the
*source's* target frame points it along the source's motion, so in a motion re-planned in
another direction the synthetic EE ran up to 5 cm from where the arm really is. Synthesis
therefore models the arm's **tracking response**: the observed position is a weighted sum
of past targets, ``o_t ≈ Σ_i w_i A_{t-i}`` (weights summing to one), and the synthetic EE
is the same blend of the changes: ``o'_t = Σ_i w_i C_{t-i} · o_{s(t)}`` with
``C_u = Â_u · A_{s(u)}^-1`` — under a pure translation of the targets this moves the source
observation by exactly the blended translation, and keeps the source's own residual (sag,
contact) as it was. The weights are fitted to the source (:func:`estimate_tracking_response`:
a pure delay followed by two first-order lags, the response of a damped spring such as a
mocap weld or an impedance controller); the orientation and the robot's points take the
change of the response's mean delay ``d``. A pure delay ``w = δ_d`` is the constant-lag
model, ``d = 0`` the paper's formula. Against re-rendered replays (PickCube, 10 demos) the
synthetic EE is 6.4 mm from the real one on average with the fitted response, 8.5 mm with
the constant lag and 19.6 mm with the paper's formula (``benchmarks/tracking_models.py``).

The observed *orientation* is, by default, the source's turned by the change
(``ee_orientation="source"``, the paper's formula): it replays the source hand's own wobble
about its commanded orientation (MetaWorld's Sawyer: a few degrees while it moves or pushes).
Where that wobble comes from the source's contacts rather than from the arm's motion, it is
the source execution's alone: replayed in a new configuration it is uncorrelated with how the
arm really turns there, and the errors add up. ``ee_orientation="response"`` observes the
orientation the arm is sent to, ``e`` steps back, with the source's mean offset from it in the
hand's frame, ``q'_t = Â_{t-e} ⊗ mean_t(A_{t-e}^-1 ⊗ o_t)``; the orientation's own delay
``e`` is the one that best explains the source (an arm may turn faster than it travels).
Against replays (section "Synthetic EE against the real one" of ``benchmarks/RESULTS.md``)
it is nearer the real hand on Assembly (2.8 against 3.4 deg mean) and farther on PickCube
(3.6 against 2.8), where the wobble follows the motion, which the re-planned motions share
with the source: so it is an option, not the default. The robot's points keep the change
``C`` either way: turned to the response orientation they land farther from the rendered
hand (PickCube 6.25 against 5.96 mm, a probe).

Both models are fitted to the one source, which shows the arm's tilt only along its own
motion. An **identified arm** (``GenerationConfig.arm``, :mod:`~.arm_identification`: a
linear model of the observed pose in the recent targets, fitted to a few open-loop
calibration executions) predicts position and orientation from the new targets instead,
plus the source's own residual within a reach fitted on the calibration runs (so a zero
change still gives the source back), and the robot's points move from the source's observed
hand to the predicted one. Against replays it is nearer on MetaWorld (PickCube 4.5 mm /
1.9 deg against 6.4 mm / 2.8 deg with the default; Assembly 3.7 mm / 2.1 deg against
5.9 / 3.4) and farther on robosuite's Panda (RobosuiteLift 1.1 mm / 0.5 deg against
0.4 / 0.02), which its IK already tracks to within a millimetre. DP3 on the same demos did
not gain from the nearer EE (the table's ``demogen_arm`` column: PickCube, StackCube and
Assembly within a few episodes of the paper's synthesis), so it is an option, not the
default, and it costs a calibration run. A **simulated arm**
(:class:`~demogen_gym.robots.arm_simulation.SimulatedArm`, config ``arm_simulation = true``) takes
the same place with the robot's own model: the targets executed by the arm alone, the
objects out of contact and nothing rendered, the source's residual (its contacts) added back
whole. Both are :class:`~.arm_identification.ArmPredictor` s; this module only asks them
where the arm is.

Point clouds are segment-and-transform, using the first frame's labels only (what a real
robot has). At each source frame every object is

* *to-do* (its skill has not begun): its points move by its configuration change;
* *doing* (from its skill's start until it is released, or its skill ends if it is never
  grasped): its points move with the hand — in a skill frame by that skill's object change
  (the transform every skill target got), in a motion frame (carried) by the EE's change;
* *done*: its points stay where they were left — frozen at the change of that moment.

Objects never take the lag model: it describes where the *arm* is, and in a skill frame
the doing object is where the skill's transform puts it — at rest on the table before the
grasp, exactly with the hand after it (the paper's rule). With the lag applied to objects
too, the first ``d`` frames of a skill moved a cube that was still at rest by the motion's
change (PickCube: 27 mm median, 80 mm max off "source + translation"). The robot's own
points and the proprio keep the lag model.

Which points are object k at source frame t is decided by the box around its first-frame
points, carried along by the EE's source motion while it is held. Everything else is the
robot, which moves with the EE. The number of points never changes.

The source's :class:`~demogen_gym.data.layout.Layout` s say where the EE pose is in the actions
and in the proprio; the proprio's other parts (gripper opening, finger joints) are copied
from the source frame, and whether the hand holds an object is
:meth:`~demogen_gym.data.layout.Layout.closed` of the actions (a gripper command > 0, or a hand's
fingers flexed past the middle of their range).

The per-source work (point membership per frame) is done once in :func:`analyse_source`;
:func:`synthesize_observations` then costs a few batched matrix products per demo.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from demogen_gym.data.layout import Part
from demogen_gym.generation.action_adaptation import arm_columns
from demogen_gym.generation.arm_identification import ArmPredictor
from demogen_gym.generation.segment_transform import transform_segments
from demogen_gym.generation.source import Segment, SourceDemo
from demogen_gym.generation.visibility import PinholeCamera, occluded_by_other_segments, refill, self_hidden
from demogen_gym.geometry.pose import (
    canonical_quat,
    invert,
    mean_quat,
    pose_to_matrix,
    quat_angle,
    quat_conjugate,
    quat_multiply,
)

__all__ = [
    "EE_ORIENTATIONS",
    "TODO",
    "DOING",
    "DONE",
    "SourceAnalysis",
    "analyse_source",
    "estimate_tracking_lag",
    "lagged_targets",
    "synthesize_observations",
    "synthesize_proprio",
    "synthesize_observations_batch",
    "segment_transforms",
    "hidden_points",
]

TODO, DOING, DONE = 0, 1, 2
_BOX_MARGIN = 0.01
_SAME = 1e-9  # a change this close to the identity is the identity
MAX_TRACKING_LAG = 10
"""Largest tracking lag (control steps) :func:`estimate_tracking_lag` considers."""
EE_ORIENTATIONS = ("source", "response")
"""How the synthetic proprio's EE orientation is made (see the module docstring)."""


@dataclass(frozen=True)
class SourceAnalysis:
    """What synthesis needs to know about a source, computed once.

    Attributes:
        stage: ``(T, K)`` stage of each object at each source frame.
        group: ``(T, N)`` per point and frame: k (1..K) for a point of object k - 1 (at
            rest or held), 0 for the robot's points.
        freeze_frame: ``(K,)`` source frame from which each object is done (T if never).
        ee_source: ``(T, 4, 4)`` source EE targets ``A_t``.
        ee_inverse: ``(T, 4, 4)`` their inverses.
        ee_quat_inverse: ``(T, 4)`` conjugates of their quaternions.
        lag: the tracking response's mean delay in control steps (see the module docstring).
        response: ``(L,)`` tracking-response weights ``w_i`` of the targets ``i`` steps back
            (sum 1); None is the pure delay ``lag``.
        source_response: ``(T, 3)`` that response to the source's own targets,
            ``sum_i w_i A_{t-i}``: the observed EE minus it is the source's residual.
        orientation_offset: ``(4,)`` the source's mean observed EE orientation relative to
            its targets ``orientation_lag`` steps back, in the hand's frame: the response
            orientation's offset (``ee_orientation="response"``); None replays the source's
            orientation.
        orientation_lag: steps the observed orientation trails the targets' (its own delay:
            an arm may turn faster than it travels).
        arm: an arm model (:class:`~.arm_identification.ArmPredictor`): when set, the synthetic EE
            pose is its prediction from the new targets, and the robot's points move from
            the source's observed hand to it; the lag model and the orientation mode then
            only time the skills.
        arm_residual: ``(T, 6)`` the source's observed pose minus the arm's prediction of it
            (position, world-frame rotation vector), which synthesis adds back near the
            source's configuration (:meth:`~.arm_identification.ArmPredictor.correct`).
    """

    stage: NDArray[np.int8]
    group: NDArray[np.int8]
    freeze_frame: NDArray[np.int64]
    ee_source: NDArray[np.float64]
    ee_inverse: NDArray[np.float64]
    ee_quat_inverse: NDArray[np.float64]
    lag: int = 0
    response: NDArray[np.float64] | None = None
    source_response: NDArray[np.float64] | None = None
    orientation_offset: NDArray[np.float64] | None = None
    orientation_lag: int = 0
    arm: ArmPredictor | None = None
    arm_residual: NDArray[np.float64] | None = None

    @property
    def tracking_weights(self) -> NDArray[np.float64]:
        """The response weights, a pure delay of ``lag`` steps when no response was fitted."""
        if self.response is not None:
            return self.response
        w = np.zeros(self.lag + 1)
        w[self.lag] = 1.0
        return w


def _parts(source: SourceDemo) -> tuple[Part, Part, NDArray[np.int64]]:
    """The EE pose part of the actions, that of the proprio, and the proprio's copied columns."""
    action_pose, _ = arm_columns(source.action_layout)
    proprio_pose, copied = arm_columns(source.agent_pos_layout)
    return action_pose, proprio_pose, copied


def _positions(source: SourceDemo) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(T, 3)`` observed EE positions and target positions of a source."""
    action_pose, proprio_pose, _ = _parts(source)
    return source.agent_pos[:, proprio_pose.position], source.actions[:, action_pose.position]


def estimate_tracking_lag(source: SourceDemo, max_lag: int = MAX_TRACKING_LAG) -> int:
    """Steps ``d`` by which the source's observed EE trails its targets.

    The ``d`` that minimises the mean distance between observed positions ``o_t`` and
    targets ``A_{t-d}``; 0 for an arm that reaches each target within its control step.
    """
    obs, target = _positions(source)
    n = len(obs)
    errors = [float(np.mean(np.linalg.norm(obs[d:] - target[: n - d], axis=1))) for d in range(min(max_lag, n - 1) + 1)]
    return int(np.argmin(errors))


_RESPONSE_LENGTH = 40
_POLES = np.round(np.arange(0.0, 0.91, 0.05), 2)


def lagged_targets(targets: NDArray[np.float64], length: int) -> NDArray[np.float64]:
    """``(length, T, ...)``: ``targets`` ``i`` steps back for ``i < length``, held at the first frame."""
    n = len(targets)
    return np.stack([targets[np.maximum(np.arange(n) - i, 0)] for i in range(length)])


def response_weights(delay: int, a: float, b: float, length: int = _RESPONSE_LENGTH) -> NDArray[np.float64]:
    """Weights of a pure ``delay`` followed by first-order lags with poles ``a`` and ``b``.

    ``w_i`` weighs the target ``i`` steps back; the weights sum to one (an arm at rest
    settles on its target). ``a = b = 0`` is the pure delay.
    """
    first = (1 - a) * a ** np.arange(length)
    second = (1 - b) * b ** np.arange(length)
    w = np.concatenate([np.zeros(delay), np.convolve(first, second)[: length - delay]])
    return w / w.sum()


def estimate_tracking_response(source: SourceDemo, max_lag: int = MAX_TRACKING_LAG) -> NDArray[np.float64]:
    """Tracking-response weights that best explain the source's observed EE positions.

    Least mean distance between ``o_t`` and ``Σ_i w_i A_{t-i} + c`` (``c``: the arm's
    steady offset, e.g. a mocap weld's sag) over a delay of up to ``max_lag`` steps and two
    poles on a 0.05 grid; the fit is a grid search, so it cannot diverge. An arm that is
    exactly ``d`` steps behind gets the pure delay ``d``.
    """
    obs, target = _positions(source)
    n = len(obs)
    lagged = lagged_targets(target, _RESPONSE_LENGTH)  # (L, T, 3)
    kernels = _response_kernels(min(max_lag, n - 1))  # (C, L)
    # The steady offset c is the mean residual: centre the observations and (linear in the targets) the lagged
    # targets once, instead of every candidate's prediction.
    centred = np.tensordot(kernels, lagged - lagged.mean(axis=1, keepdims=True), axes=(1, 0))  # (C, T, 3)
    centred -= obs - obs.mean(axis=0)
    errors = np.sqrt(centred[..., 0] ** 2 + centred[..., 1] ** 2 + centred[..., 2] ** 2).mean(axis=1)
    # Ties (a source that never moves: every candidate explains it) go to the simplest response, the first
    # candidate; candidates within a picometre of the best are ties, whatever the rounding of their sums.
    best = np.flatnonzero(errors <= errors.min() + _TIE * (1.0 + errors.min()))[0]
    return kernels[int(best)].copy()


_TIE = 1e-12


@functools.cache
def _response_kernels(max_delay: int) -> NDArray[np.float64]:
    """``(C, L)`` the weights of every candidate response (delays ``0..max_delay``, pole pairs ``b <= a``).

    The same for every source of a length: built once per process. Row ``d * P + j`` is
    :func:`response_weights` of delay ``d`` and the ``j``-th of the ``P`` pole pairs, bit for bit
    (tested): a delay only shifts the pair's convolution, so each of the ~190 convolutions is made
    once, not once per delay (~2,000 of them took ~40 ms of a process's first parse).
    """
    length = _RESPONSE_LENGTH
    steps = np.arange(length)
    pairs = [(a, b) for a in _POLES for b in _POLES if b <= a]
    convolved = np.stack([np.convolve((1 - a) * a**steps, (1 - b) * b**steps)[:length] for a, b in pairs])
    shifted = np.zeros((max_delay + 1, len(pairs), length))
    for d in range(min(max_delay, length - 1) + 1):
        shifted[d, :, d:] = convolved[:, : length - d]
    shifted = shifted.reshape(-1, length)
    kernels = shifted / shifted.sum(axis=1, keepdims=True)
    kernels.setflags(write=False)
    return kernels


def _mean_delay(weights: NDArray[np.float64]) -> int:
    return int(round(float(np.arange(len(weights)) @ weights)))


def _is_identity(T: NDArray[np.float64]) -> NDArray[np.bool_]:
    return np.all(np.abs(T - np.eye(4)) <= _SAME, axis=(-2, -1))


def _skill_of(segments: Sequence[Segment], k: int) -> Segment:
    return next(s for s in segments if s.kind == "skill" and s.obj == k)


def analyse_source(
    source: SourceDemo,
    segments: Sequence[Segment],
    lag: int | None = None,
    ee_orientation: str = "source",
    arm: ArmPredictor | None = None,
) -> SourceAnalysis:
    """Stages, point membership, freeze frames and tracking lag of a parsed source demo.

    Args:
        source: the source demo.
        segments: its parse.
        lag: the arm's tracking lag in steps; None estimates it from the source.
        ee_orientation: one of :data:`EE_ORIENTATIONS`: ``"response"`` also fits the
            orientation offset (see the module docstring).
        arm: an arm model (identified or simulated) that predicts the synthetic EE pose (None: the
            source-fitted models above).

    Raises:
        ValueError: for an unknown ``ee_orientation`` or a negative ``lag``.
    """
    if ee_orientation not in EE_ORIENTATIONS:
        raise ValueError(f"ee_orientation must be one of {list(EE_ORIENTATIONS)}, got {ee_orientation!r}")
    t_len, k_len = source.length, len(source.object_names)
    action_pose, proprio_pose, _ = _parts(source)
    grip = source.action_layout.closed(source.actions, action_pose.arm)
    A = pose_to_matrix(source.actions[:, action_pose.slice])
    obs_poses = pose_to_matrix(source.agent_pos[:, proprio_pose.slice])
    first = source.point_clouds[0][:, :3]
    stage = np.zeros((t_len, k_len), np.int8)
    group = np.zeros((t_len, source.point_clouds.shape[1]), np.int8)
    freeze = np.full(k_len, t_len, np.int64)
    pts = source.point_clouds[:, :, :3].astype(np.float64)
    for k in range(k_len):
        skill = _skill_of(segments, k)
        closes = np.flatnonzero(grip[skill.start : skill.end])
        if len(closes) and not grip[skill.start]:  # the gripper closes on this object
            g = skill.start + int(closes[0])
            opens = np.flatnonzero(~grip[g:])
            freeze[k] = g + int(opens[0]) if len(opens) else t_len
        else:
            g = None
            freeze[k] = skill.end
        t = np.arange(t_len)
        stage[:, k] = np.where(t < skill.start, TODO, np.where(t < freeze[k], DOING, DONE))
        # Where object k is in the source at each frame: still, or carried by the hand.
        carry = np.tile(np.eye(4), (t_len, 1, 1))
        if g is not None:
            held = obs_poses[np.clip(np.arange(t_len), g, max(freeze[k] - 1, g))] @ invert(obs_poses[g])
            carry[g:] = held[g:]
        mine = first[source.first_frame_labels == k + 1]
        lo, hi = mine.min(0) - _BOX_MARGIN, mine.max(0) + _BOX_MARGIN
        # Only the carried frames are rotated: a still object's frames are the points themselves (exactly what
        # the identity transform gives), which spares the einsum over most of the demo.
        local = pts
        if g is not None:
            local = pts.copy()
            local[g:] = (pts[g:] - carry[g:, None, :3, 3]) @ carry[g:, :3, :3]  # R^T (p - t), row vectors
        inside = np.all((local >= lo) & (local <= hi), axis=2)
        group[inside & (group == 0)] = k + 1
    response = None
    if lag is None:
        response = estimate_tracking_response(source)
        lag = _mean_delay(response)
        if np.count_nonzero(response) == 1:  # a pure delay: the exact constant-lag model
            response = None
    elif lag < 0:
        raise ValueError(f"tracking lag must be a non-negative number of steps, got {lag}")
    analysis = SourceAnalysis(
        stage,
        group,
        freeze,
        A,
        invert(A),
        quat_conjugate(source.actions[:, action_pose.quaternion]),
        int(lag),
        response,
    )
    weights = analysis.tracking_weights
    src_response = sum(
        w * source.actions[np.maximum(np.arange(t_len) - i, 0), action_pose.position] for i, w in enumerate(weights)
    )
    analysis = replace(analysis, source_response=np.asarray(src_response, float))
    if arm is not None:
        a, seen = source.actions.astype(np.float64), source.agent_pos.astype(np.float64)
        residual = arm.residual(
            a[:, action_pose.position],
            a[:, action_pose.quaternion],
            source.action_layout.closed(a, action_pose.arm).astype(float),
            seen[:, proprio_pose.position],
            seen[:, proprio_pose.quaternion],
        )
        analysis = replace(analysis, arm=arm, arm_residual=residual)
    if ee_orientation == "response":
        offset, orientation_lag = _orientation_response(source)
        analysis = replace(analysis, orientation_offset=offset, orientation_lag=orientation_lag)
    return analysis


def _orientation_response(source: SourceDemo) -> tuple[NDArray[np.float64], int]:
    """The offset and delay that best explain the source's observed orientations from its targets'.

    For each delay ``d`` up to :data:`MAX_TRACKING_LAG` the offset is the mean of
    ``A_{t-d}^-1 ⊗ o_t``; the delay is the one whose model ``A_{t-d} ⊗ offset`` is nearest the
    observations on average (ties, e.g. a source that never turns, go to the shortest).
    """
    action_pose, proprio_pose, _ = _parts(source)
    observed = source.agent_pos[:, proprio_pose.quaternion]
    sent = lagged_targets(source.actions[:, action_pose.quaternion], min(MAX_TRACKING_LAG, len(observed) - 1) + 1)
    offsets = [mean_quat(quat_multiply(quat_conjugate(q), observed)) for q in sent]
    errors = np.array([np.mean(quat_angle(quat_multiply(q, o), observed)) for q, o in zip(sent, offsets, strict=True)])
    d = int(np.flatnonzero(errors <= errors.min() + 1e-12)[0])
    return offsets[d], d


def synthesize_observations(
    source: SourceDemo,
    analysis: SourceAnalysis,
    actions: NDArray[np.float64],
    source_frame: NDArray[np.int64],
    transforms: NDArray[np.float64],
    action_matrices: NDArray[np.float64] | None = None,
    *,
    segments: Sequence[Segment],
    camera: PinholeCamera | None = None,
    self_occlusion: bool = True,
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int8]]:
    """Proprio, point clouds and object stages of a generated demo.

    Args:
        source: the source demo.
        analysis: :func:`analyse_source` of it.
        actions: ``(T', 8)`` adapted actions.
        source_frame: ``(T',)`` source frame of each output frame.
        transforms: ``(K, 4, 4)`` per-object configuration changes.
        action_matrices: ``(T', 4, 4)`` of ``actions`` if already computed.
        segments: the output frame ranges of the segments (``AdaptedActions.segments``):
            in a skill frame every held object moves with that skill's object change.
        camera: camera-aware synthesis (:mod:`~.visibility`): points the moved scene hides
            from this camera are removed and their slots refilled; None keeps every point
            (the paper's segment-and-transform).
        self_occlusion: with ``camera``, also remove what segments turn away from it.

    Returns:
        ``agent_pos`` ``(T', 8)``, ``point_cloud`` ``(T', N, D)`` and stages ``(T', K)``.
    """
    mats = _action_matrices(source, actions, action_matrices)
    # One demo is a batch of one: the formulas live once, in _synthesize.
    agent, clouds, stages, seg_T = _synthesize(
        source, analysis, actions[None], source_frame, transforms[None], mats[None], segments
    )
    agent, result, seg_T = agent[0], clouds[0], seg_T[0]
    if camera is not None:
        s = source_frame
        source_xyz = source.point_clouds[s, :, :3]
        removed = hidden_points(source_xyz, result[..., :3], analysis.group[s], seg_T, camera, self_occlusion)
        refill(result, removed)
    return agent, result, stages


def synthesize_observations_batch(
    source: SourceDemo,
    analysis: SourceAnalysis,
    actions: NDArray[np.float64],
    source_frame: NDArray[np.int64],
    transforms: NDArray[np.float64],
    action_matrices: NDArray[np.float64],
    *,
    segments: Sequence[Segment],
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int8]]:
    """:func:`synthesize_observations` (no camera) of ``M`` demos sharing one frame layout.

    The ``M`` demos' frames are laid end to end and go through the formulas as one demo of
    ``M * T'`` frames (the lag indices kept within each demo), and every cloud is moved by
    one call of :func:`~.segment_transform.transform_segments`. :func:`synthesize_observations`
    is this with ``M = 1`` (plus the camera-aware step), so the two cannot drift apart.

    Args:
        source: the source demo.
        analysis: :func:`analyse_source` of it.
        actions: ``(M, T', 8)`` adapted actions.
        source_frame: ``(T',)`` source frame of each output frame (shared).
        transforms: ``(M, K, 4, 4)`` per-demo object changes.
        action_matrices: ``(M, T', 4, 4)`` of ``actions``.
        segments: the shared output frame ranges of the segments.

    Returns:
        ``agent_pos`` ``(M, T', 8)``, ``point_cloud`` ``(M, T', N, D)`` and stages ``(T', K)``.
    """
    agent, clouds, stages, _ = _synthesize(
        source, analysis, actions, source_frame, transforms, action_matrices, segments
    )
    return agent, clouds, stages


def _synthesize(
    source: SourceDemo,
    analysis: SourceAnalysis,
    actions: NDArray[np.float64],
    source_frame: NDArray[np.int64],
    transforms: NDArray[np.float64],
    action_matrices: NDArray[np.float64],
    segments: Sequence[Segment],
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int8], NDArray[np.float64]]:
    """Proprio, clouds, stages and segment transforms ``(M, T', K + 1, 4, 4)`` of M demos."""
    m_len, n = actions.shape[:2]
    agent, change = _proprio(source, analysis, actions, source_frame, action_matrices)
    transforms = np.where(_is_identity(transforms)[..., None, None], np.eye(4), transforms)
    seg_T = _segment_transforms(analysis, source_frame, change.reshape(m_len, n, 4, 4), transforms, segments)
    k1 = seg_T.shape[2]
    s = np.tile(source_frame, m_len)
    clouds = transform_segments(source.point_clouds, s, analysis.group, seg_T.reshape(m_len * n, k1, 4, 4))
    stages = analysis.stage[source_frame]
    return agent.reshape(m_len, n, -1), clouds.reshape(m_len, n, *clouds.shape[1:]), stages, seg_T


def synthesize_proprio(
    source: SourceDemo,
    analysis: SourceAnalysis,
    actions: NDArray[np.float64],
    source_frame: NDArray[np.int64],
    action_matrices: NDArray[np.float64] | None = None,
) -> NDArray[np.float32]:
    """The ``agent_pos`` ``(T', D)`` of :func:`synthesize_observations` alone: the EE as the arm will track it.

    For checks that need the predicted EE but not the clouds (the obstacle planner's
    tracked-hand check), at a fraction of the cost; the same formulas, so the same values.
    """
    mats = _action_matrices(source, actions, action_matrices)
    return _proprio(source, analysis, actions[None], source_frame, mats[None])[0]


def _action_matrices(
    source: SourceDemo, actions: NDArray[np.float64], action_matrices: NDArray[np.float64] | None
) -> NDArray[np.float64]:
    """``(T', 4, 4)`` of one demo's EE-pose actions: the given ones, else computed from ``actions``."""
    if action_matrices is not None:
        return action_matrices
    return pose_to_matrix(actions[:, _parts(source)[0].slice])


def _proprio(
    source: SourceDemo,
    analysis: SourceAnalysis,
    actions: NDArray[np.float64],
    source_frame: NDArray[np.int64],
    action_matrices: NDArray[np.float64],
) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
    """Proprio ``(M * T', D)`` of M demos, and the robot points' change ``(M * T', 4, 4)``."""
    m_len, n = actions.shape[:2]
    action_pose, proprio_pose, copied = _parts(source)
    POS, QUAT = proprio_pose.position, proprio_pose.quaternion  # noqa: N806 -- the pose module's names
    offset = (np.arange(m_len) * n)[:, None]
    s = np.tile(source_frame, m_len)
    flat_actions = actions.reshape(m_len * n, -1)
    mats = action_matrices.reshape(m_len * n, 4, 4)
    # Orientation (and the robot points' rotation) from the change of the response's mean
    # delay d: C_t = Â_{t-d} A_{s(t-d)}^-1 (lag indices kept within each demo).
    lagged = (offset + np.maximum(np.arange(n) - analysis.lag, 0)).ravel()
    change = mats[lagged] @ analysis.ee_inverse[s[lagged]]
    # Position: the response to the new targets plus the source's own residual (sag, contact)
    # at that frame, turned with the change: o'_t = sum_i w_i Â_{t-i} + R_t (o_s - sum_i w_i A_{s-i}).
    # Written with the residual of the *source frame*, it stays right where the generated
    # demo's frames do not map one to one onto the source's (holds, re-timed motions).
    weights = analysis.tracking_weights
    blended = np.zeros((m_len * n, 3))
    for i in np.flatnonzero(weights):
        blended += weights[i] * flat_actions[(offset + np.maximum(np.arange(n) - i, 0)).ravel(), action_pose.position]
    residual = source.agent_pos[s, POS] - analysis.source_response[s]
    obs_pos = blended + np.einsum("tij,tj->ti", change[:, :3, :3], residual)
    # The robot's points move rigidly with the EE: turned by C_t, placed at o'_t.
    change[:, :3, 3] = obs_pos - np.einsum("tij,tj->ti", change[:, :3, :3], source.agent_pos[s, POS])
    # Where nothing moved use the identity itself, so that a zero change gives the source back
    # bit for bit (A_t A_t^-1 and T0 T0^-1 are identities only up to rounding).
    still = _is_identity(change)
    change[still] = np.eye(4)
    if analysis.arm is not None:
        obs_pos, obs_quat, change = _identified(source, analysis, actions, s)
        still = np.zeros(len(s), bool)  # the model predicts every frame, the source's included
    elif analysis.orientation_offset is None:
        q_change = quat_multiply(flat_actions[lagged][:, action_pose.quaternion], analysis.ee_quat_inverse[s[lagged]])
        obs_quat = canonical_quat(quat_multiply(q_change, source.agent_pos[s, QUAT]))
    else:  # the response orientation: the lagged target with the source's mean offset, its wobble left out
        turned = (offset + np.maximum(np.arange(n) - analysis.orientation_lag, 0)).ravel()
        lagged_quat = flat_actions[turned][:, action_pose.quaternion]
        obs_quat = canonical_quat(quat_multiply(lagged_quat, analysis.orientation_offset))
    # The proprio's other parts (gripper opening, finger joints) are the source frame's.
    agent = np.empty((len(s), source.agent_pos_layout.dim), np.float32)
    agent[:, proprio_pose.slice] = np.concatenate([obs_pos, obs_quat], 1)
    agent[:, copied] = source.agent_pos[s][:, copied]
    agent[still] = source.agent_pos[s[still]]
    return agent, change


def _identified(
    source: SourceDemo, analysis: SourceAnalysis, actions: NDArray[np.float64], s: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The identified arm's EE positions, quaternions and robot-point changes of M demos (flattened).

    The source's residual is added back with the weight of its reach at each frame's distance
    between the new target and the source frame's, so a zero change gives the source's pose.
    """
    arm, residual = analysis.arm, analysis.arm_residual
    assert arm is not None and residual is not None  # the caller's branch
    action_pose, proprio_pose, _ = _parts(source)
    pos, quat = [], []
    for a in actions:
        grip = source.action_layout.closed(a, action_pose.arm).astype(float)
        pos_a, quat_a = arm.predict(a[:, action_pose.position], a[:, action_pose.quaternion], grip)
        pos.append(pos_a)
        quat.append(quat_a)
    flat = actions.reshape(-1, actions.shape[-1])
    distance = np.linalg.norm(flat[:, action_pose.position] - source.actions[s][:, action_pose.position], axis=1)
    obs_pos, obs_quat = arm.correct(np.concatenate(pos), np.concatenate(quat), residual[s], distance)
    # The robot's points were seen on the source's real hand: they move from there to the predicted one.
    observed = pose_to_matrix(source.agent_pos[s][:, proprio_pose.slice].astype(np.float64))
    predicted = pose_to_matrix(np.concatenate([obs_pos, obs_quat], axis=1))
    return obs_pos, canonical_quat(obs_quat), predicted @ invert(observed)


def _segment_transforms(
    analysis: SourceAnalysis,
    source_frame: NDArray[np.int64],
    change: NDArray[np.float64],
    transforms: NDArray[np.float64],
    segments: Sequence[Segment],
) -> NDArray[np.float64]:
    """:func:`segment_transforms` of M demos: ``change`` ``(M, T', 4, 4)``, ``transforms`` ``(M, K, 4, 4)``."""
    m_len, n = change.shape[:2]
    # What a held object moves with: the skill's object change in skill frames (exact, no
    # lag: see the module docstring), the EE's change while carried through a motion.
    held = change.copy()
    for seg in segments:
        if seg.kind == "skill":
            held[:, seg.start : seg.end] = transforms[:, seg.obj, None]
    k_len = transforms.shape[1]
    seg_T = np.empty((m_len, n, k_len + 1, 4, 4))
    seg_T[:, :, 0] = change
    for k in range(k_len):
        released = np.flatnonzero(source_frame >= analysis.freeze_frame[k])
        frozen = held[:, released[0]] if len(released) else transforms[:, k]
        stage = analysis.stage[source_frame, k][None, :, None, None]
        seg_T[:, :, k + 1] = np.where(
            stage == DONE, frozen[:, None], np.where(stage == DOING, held, transforms[:, k, None])
        )
    return seg_T


def segment_transforms(
    analysis: SourceAnalysis,
    source_frame: NDArray[np.int64],
    change: NDArray[np.float64],
    transforms: NDArray[np.float64],
    segments: Sequence[Segment],
) -> NDArray[np.float64]:
    """``(T', K + 1, 4, 4)``: per output frame, how the robot (0) and each object (k + 1) move.

    The robot moves with the EE change (lag model included); an object to-do with its
    configuration change, doing with the hand — the skill's object change in skill frames,
    the EE change while carried — and done frozen at the change of its release.
    """
    return _segment_transforms(analysis, source_frame, change[None], transforms[None], segments)[0]


def hidden_points(
    source_xyz: NDArray[np.float32],
    moved_xyz: NDArray[np.float32],
    group: NDArray[np.int8],
    seg_T: NDArray[np.float64],
    camera: PinholeCamera,
    self_occlusion: bool = True,
    min_rotation_deg: float = 5.0,
) -> NDArray[np.bool_]:
    """Points the camera sees in the source frame but not in the synthetic one.

    Args:
        source_xyz: ``(T', N, 3)`` the source frames' points.
        moved_xyz: ``(T', N, 3)`` the same points moved.
        group: ``(T', N)`` segment of each point (0 robot, k + 1 object k).
        seg_T: ``(T', K + 1, 4, 4)`` how each segment moved (:func:`segment_transforms`).
        camera: the source's camera.
        self_occlusion: also remove the points a segment turns away from the camera (HPR
            and the back-face test of :func:`~.visibility.self_hidden`) for segments turned
            by at least ``min_rotation_deg``.
        min_rotation_deg: segments turned by less keep the source's self-occlusion. A
            translated segment is seen from a direction a few degrees off, but a single view
            cannot show faces it never held, and running the test on translations changed
            PickCube's / BoxLid's Chamfer by +0.3 / +0.5 % at ~10x the cost.

    Returns:
        ``(T', N)`` True for the points to remove.
    """
    removed = occluded_by_other_segments(moved_xyz, group, camera) & ~occluded_by_other_segments(
        source_xyz, group, camera
    )
    if not self_occlusion:
        return removed
    eye = camera.position
    # cos of the rotation angle = (trace(R) - 1) / 2; turned enough where it is below the bound.
    turned = (np.trace(seg_T[..., :3, :3], axis1=-2, axis2=-1) - 1.0) / 2.0 < np.cos(np.deg2rad(min_rotation_deg))
    for t, g in zip(*np.nonzero(turned), strict=True):
        mine = np.flatnonzero(group[t] == g)
        if len(mine) == 0:
            continue
        pts = source_xyz[t, mine].astype(np.float64)
        eye_src = invert(seg_T[t, g]) @ np.append(eye, 1.0)
        removed[t, mine] |= self_hidden(pts, eye_src[:3], eye) & ~self_hidden(pts, eye, eye)
    return removed

"""Importing source demos in the official DemoGen release's layout (TEA-Lab/DemoGen).

The release's real-robot zarrs hold ``data/state`` ``(T, 7)`` (EE position, Euler angles in
scipy's ``"XYZ"`` order, gripper -1 open / +1 closed), ``data/action`` ``(T, 7)`` (deltas of
the state, the gripper absolute), ``data/point_cloud`` ``(T, N, 6)`` (xyz in the robot base
frame, RGB in 0..255) and ``meta/episode_ends``; objects are labelled only by a SAM mask of
each episode's first camera image, and the parse is given by hand as the first frame of
each segment. :func:`import_demogen` turns that into this package's layout:

* ``agent_pos``: position, quaternion (w, x, y, z) from the Euler angles, opening
  ``(1 - g) / 2`` (1 = open);
* ``action``: absolute targets, ``state[t] + delta[t]`` for position and Euler angles
  (what the release's delta means: ``action[t] ≈ state[t + 1] - state[t]``), the gripper
  command as it is (+1 closes, as here); datasets whose actions are already absolute
  targets are taken as they are;
* colours scaled to [0, 1];
* first-frame labels: frame 0's points projected with the camera into each object's mask
  (``MASK_DIR/<episode>/<object>.jpg``, pixel > 128), later objects winning overlaps;
* initial object poses: the x-y centre of each object's labelled points, on the base plane
  (z = 0) with the identity orientation, so that a generation target in the workspace is a
  pure x-y translation, as the release generates;
* the parsing frames as the dataset's manual segments, and a generation workspace of
  ±``generation_range`` in x and y around the objects' mean source position.

Example:
    >>> import_demogen("flower.zarr", "sam_mask/flower", ["flowers tied with twine", "white vase"],
    ...                [0, 6, 68, 83], "data/source/flower.zarr")  # doctest: +SKIP
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import zarr
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode
from demogen_gym.exceptions import DatasetError, MalformedDatasetError, MissingKeyError
from demogen_gym.geometry.camera import project
from demogen_gym.geometry.pose import canonical_quat
from demogen_gym.geometry.workspace import ObjectRange, Workspace

__all__ = [
    "RELEASE_INTRINSICS",
    "RELEASE_EXTRINSICS",
    "RELEASE_RESOLUTION",
    "ImportConfig",
    "ImportedDataset",
    "agent_pos_from_state",
    "absolute_actions",
    "ALIGNMENT_TOLERANCE",
    "ALIGNMENT_SHIFTS",
    "Alignment",
    "detect_action_mode",
    "detect_alignment",
    "shift_actions",
    "labels_from_masks",
    "manual_segments_from_parsing_frames",
    "import_demogen",
    "main",
]

RELEASE_INTRINSICS = np.array(
    [[1354.796875, 0.0, 986.0130004882812], [0.0, 1354.6197509765625, 548.7333374023438], [0.0, 0.0, 1.0]]
)
"""Pinhole K of the release's real-robot camera (its 1920 x 1080 image)."""
RELEASE_EXTRINSICS = np.array(
    [
        [0.045808, 0.352143, -0.934824, 1.227412],
        [0.998593, 0.008892, 0.052282, -0.019193],
        [0.026723, -0.935904, -0.35124, 0.376312],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
"""World (robot base) from camera of the release's camera, OpenCV axes."""
RELEASE_RESOLUTION = (1920, 1080)
"""(width, height) of the release's camera image, on which the masks are drawn."""

_STATE_KEY = "data/state"
_ACTION_KEY = "data/action"
_CLOUD_KEY = "data/point_cloud"
_MASK_THRESHOLD = 128  # the release's: a JPEG mask pixel above it is the object
ActionMode = Literal["auto", "delta", "absolute"]
ALIGNMENT_TOLERANCE = 0.003
"""Metres: the mean distance (over moving steps) by which the aligned actions may miss the next state.

The release's flower and mug datasets miss by 2.0 and 2.1 mm as the release reads them
(shift 0) and by 0.0 mm with shift +1; copies lagged by one more frame miss by 4.4 and 5.1 mm
at shift 0."""
MAX_POSITION = 5.0
"""Metres: the farthest a state or cloud coordinate may be from the robot's base (a tabletop arm's
reach is about 1 m; the release's clouds are cropped to its workspace)."""
_MOVING_STEP = 0.001  # m: steps shorter than this say nothing about the alignment
ALIGNMENT_SHIFTS = (-2, -1, 0, 1, 2)
"""Shifts tried: ``action[t + k]`` is taken as the step from ``state[t]`` to ``state[t + 1]``."""


@dataclass(frozen=True)
class ImportConfig:
    """How to read a DemoGen-release dataset.

    Attributes:
        objects: mask names, in object order (object k's skill is the k-th skill).
        parsing_frames: first frame of each segment, ``motion-1, skill-1, motion-2,
            skill-2, ...`` (two per object), the same for every episode.
        generation_range: half-width (m) of the x-y generation range of each object.
        intrinsics: 3x3 K of the camera the masks were drawn with.
        extrinsics: 4x4 world-from-camera (OpenCV axes).
        resolution: (width, height) of the mask images.
        actions: ``"delta"`` (the release's), ``"absolute"`` (targets already), or
            ``"auto"`` (whichever the next state matches better).
        euler_order: scipy order of the state's angles (the release's real-robot code: ``"XYZ"``).
        env_id: the env id stored with the dataset.
        action_shift: ``k`` such that ``action[t + k]`` is the step from ``state[t]`` to
            ``state[t + 1]`` (0: the release's usual alignment; 1: each action is the change
            that led to its own state); None detects it (:func:`detect_alignment`).
        alignment_tolerance: metres; the detected alignment's median position miss must be
            within it, or the import is refused.
    """

    objects: tuple[str, ...]
    parsing_frames: tuple[int, ...]
    generation_range: float = 0.10
    intrinsics: NDArray[np.float64] = field(default_factory=RELEASE_INTRINSICS.copy)
    extrinsics: NDArray[np.float64] = field(default_factory=RELEASE_EXTRINSICS.copy)
    resolution: tuple[int, int] = RELEASE_RESOLUTION
    actions: ActionMode = "auto"
    euler_order: str = "XYZ"
    env_id: str = keys.REAL_ROBOT_ENV_ID
    action_shift: int | None = None
    alignment_tolerance: float = ALIGNMENT_TOLERANCE

    def __post_init__(self) -> None:
        if not 0 < self.alignment_tolerance < math.inf:
            raise ValueError(f"--alignment-tolerance must be a positive number (m), got {self.alignment_tolerance}")
        if not re.fullmatch(r"[xyz]{3}|[XYZ]{3}", self.euler_order):
            raise ValueError(
                f"--euler-order {self.euler_order!r}: expected three axes, all of xyz (extrinsic) or all of XYZ "
                "(intrinsic), e.g. XYZ"
            )
        if not self.objects:
            raise ValueError("give at least one object name")
        if len(set(self.objects)) != len(self.objects):
            raise ValueError(f"object names must be distinct, got {list(self.objects)}")
        if len(self.parsing_frames) != 2 * len(self.objects):
            raise ValueError(
                f"parsing frames must be motion/skill first frames, two per object ({2 * len(self.objects)} "
                f"for {list(self.objects)}), got {list(self.parsing_frames)}"
            )
        if not 0 < self.generation_range < math.inf:  # 0: every target is the source's own configuration
            raise ValueError(f"--generation-range must be a positive half-width in m, got {self.generation_range}")
        if self.actions not in ("auto", "delta", "absolute"):
            raise ValueError(f"actions must be 'auto', 'delta' or 'absolute', got {self.actions!r}")
        for name, value, shape in (("intrinsics", self.intrinsics, (3, 3)), ("extrinsics", self.extrinsics, (4, 4))):
            if np.shape(value) != shape:
                size = f"{shape[0]}x{shape[1]}"
                raise ValueError(f"--{name}: the camera's {name} must be {size}, got shape {np.shape(value)}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"--{name}: the camera's {name} must be finite, got {np.asarray(value).tolist()}")


@dataclass(frozen=True)
class ImportedDataset:
    """What :func:`import_demogen` wrote.

    Attributes:
        path: the output dataset.
        config_path: the generation config beside it (its manual segments).
        action_mode: ``"delta"`` or ``"absolute"``, as read.
        alignment: the action/state alignment used (:class:`Alignment`).
        manual_segments: per object, its skill's ``(start, end)`` frames.
        labelled_points: ``(E, K)`` first-frame points labelled per episode and object.
    """

    path: Path
    config_path: Path
    action_mode: str
    manual_segments: tuple[tuple[int, int], ...]
    labelled_points: NDArray[np.int64]
    alignment: Alignment | None = None


@dataclass(frozen=True)
class Alignment:
    """How a dataset's actions line up with its states.

    Attributes:
        mode: ``"delta"`` or ``"absolute"``.
        shift: ``action[t + shift]`` is the step from ``state[t]`` to ``state[t + 1]``.
        mean_miss: metres; mean distance (over moving steps) of the aligned targets from the
            next state's position.
        misses: ``{(mode, shift): miss}`` of every reading tried.
    """

    mode: str
    shift: int
    mean_miss: float
    misses: dict[tuple[str, int], float] = field(default_factory=dict)

    def describe(self) -> str:
        """One line: the reading, and the next best one for comparison."""
        others = sorted((v, k) for k, v in self.misses.items() if k != (self.mode, self.shift))
        line = f"actions read as {self.mode}, shift {self.shift:+d} (mean miss {self.mean_miss * 1000:.1f} mm"
        if others:
            v, (mode, shift) = others[0]
            line += f"; {'best' if v < self.mean_miss else 'next best'} {mode} {shift:+d}: {v * 1000:.1f} mm"
        return line + ")"


def agent_pos_from_state(state: NDArray[Any], euler_order: str = "XYZ") -> NDArray[np.float32]:
    """``(T, 8)`` agent_pos of a release ``(T, 7)`` state: quaternion (w, x, y, z), opening in [0, 1]."""
    quat = Rotation.from_euler(euler_order, np.asarray(state[:, 3:6], float)).as_quat(scalar_first=True)
    opening = (1.0 - np.asarray(state[:, 6], float)) / 2.0  # -1 open -> 1, +1 closed -> 0
    return np.concatenate([state[:, :3], canonical_quat(quat), opening[:, None]], axis=1).astype(np.float32)


def detect_action_mode(state: NDArray[Any], action: NDArray[Any], ends: NDArray[np.int64]) -> str:
    """``"delta"`` or ``"absolute"``: which reading of the positions the next state matches better."""
    starts = np.concatenate([[0], ends[:-1]])
    t = np.concatenate([np.arange(s, e - 1) for s, e in zip(starts, ends, strict=True)])
    if len(t) == 0:
        raise MalformedDatasetError("every episode has one frame: cannot tell delta from absolute actions")
    as_delta = np.abs(state[t, :3] + action[t, :3] - state[t + 1, :3]).mean()
    as_absolute = np.abs(action[t, :3] - state[t + 1, :3]).mean()
    return "delta" if as_delta <= as_absolute else "absolute"


def _transitions(ends: NDArray[np.int64], shift: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Frames ``t`` (with ``t + 1`` and ``t + shift`` in the same episode) and ``t + shift``."""
    starts = np.concatenate([[0], ends[:-1]])
    t = [np.arange(max(s, s - shift), min(e - 1, e - shift)) for s, e in zip(starts, ends, strict=True)]
    frames = np.concatenate(t).astype(np.int64) if t else np.zeros(0, np.int64)
    return frames, frames + shift


def detect_alignment(
    state: NDArray[Any],
    action: NDArray[Any],
    ends: NDArray[np.int64],
    modes: Sequence[str] = ("delta", "absolute"),
    shifts: Sequence[int] = ALIGNMENT_SHIFTS,
    tolerance: float = ALIGNMENT_TOLERANCE,
) -> Alignment:
    """The reading (mode and shift) whose actions reach the next state, by median position miss.

    For each mode and shift ``k``, the target of the step from ``state[t]`` is
    ``state[t] + action[t + k]`` (delta) or ``action[t + k]`` (absolute), and its miss is the
    distance of its position from ``state[t + 1]``'s, averaged over the steps where the arm
    moves more than 1 mm. The release's own reading (shift 0, the first mode) is kept when
    it is within ``tolerance`` (imports of data read right so far do not change); otherwise
    the reading with the smallest miss wins (ties: the smaller ``|k|``, then delta).

    Raises:
        MalformedDatasetError: if no reading's median miss is within ``tolerance`` (one line),
            or no episode has two frames.
    """
    state = np.asarray(state, float)
    action = np.asarray(action, float)
    misses: dict[tuple[str, int], float] = {}
    for shift in shifts:
        t, a = _transitions(ends, shift)
        # Moving steps only: on a still arm every reading fits (a zero step, a zero delta).
        moving = np.linalg.norm(state[t + 1, :3] - state[t, :3], axis=1) > _MOVING_STEP
        t, a = t[moving], a[moving]
        if len(t) == 0:
            continue
        for mode in modes:
            target = state[t, :3] + action[a, :3] if mode == "delta" else action[a, :3]
            misses[(mode, shift)] = float(np.mean(np.linalg.norm(target - state[t + 1, :3], axis=1)))
    if not misses:
        raise MalformedDatasetError("every episode is too short to tell how its actions align with its states")
    order = {m: i for i, m in enumerate(("delta", "absolute"))}
    (mode, shift), miss = min(misses.items(), key=lambda kv: (kv[1], abs(kv[0][1]), order.get(kv[0][0], 2)))
    release = (modes[0], 0)
    if release in misses and misses[release] <= tolerance and (mode, shift) != release:
        (mode, shift), miss = release, misses[release]
    if miss > tolerance:
        raise MalformedDatasetError(
            f"no action/state alignment fits: the best ({mode}, shift {shift:+d}) misses the next state by "
            f"{miss * 1000:.1f} mm on average (tolerance {tolerance * 1000:.1f} mm; tried {list(modes)} x "
            f"shifts {list(shifts)})"
        )
    return Alignment(mode, int(shift), miss, misses)


def shift_actions(action: NDArray[Any], ends: NDArray[np.int64], shift: int, mode: str) -> NDArray[np.float64]:
    """Release actions realigned so that ``out[t]`` is the step from ``state[t]``: ``out[t] = action[t + shift]``.

    Where ``t + shift`` falls outside ``t``'s episode, the pose part is a zero delta (delta
    mode: hold the state) or the nearest frame's target (absolute), and the gripper the
    nearest frame's command.
    """
    action = np.asarray(action, float)
    if shift == 0:
        return action.copy()
    starts = np.concatenate([[0], ends[:-1]])
    out = np.empty_like(action)
    for s, e in zip(starts, ends, strict=True):
        t = np.arange(s, e)
        src = np.clip(t + shift, s, e - 1)
        out[s:e] = action[src]
        outside = (t + shift < s) | (t + shift > e - 1)
        if mode == "delta":
            out[s:e][outside, :6] = 0.0
    return out


def absolute_actions(
    state: NDArray[Any], action: NDArray[Any], mode: str, euler_order: str = "XYZ"
) -> NDArray[np.float32]:
    """``(T, 8)`` absolute EE-pose targets of release ``(T, 7)`` actions (``mode`` ``"delta"``/``"absolute"``)."""
    state = np.asarray(state, float)
    action = np.asarray(action, float)
    pose6 = state[:, :6] + action[:, :6] if mode == "delta" else action[:, :6]
    quat = Rotation.from_euler(euler_order, pose6[:, 3:6]).as_quat(scalar_first=True)
    return np.concatenate([pose6[:, :3], canonical_quat(quat), action[:, 6:7]], axis=1).astype(np.float32)


def _read_mask(path: Path, resolution: tuple[int, int]) -> NDArray[np.bool_]:
    from PIL import Image

    if not path.is_file():
        raise MissingKeyError(f"{path}: no such mask (expected MASK_DIR/<episode>/<object>.jpg)")
    with Image.open(path) as img:
        mask = np.asarray(img.convert("L")) > _MASK_THRESHOLD
    if mask.shape != (resolution[1], resolution[0]):
        raise MalformedDatasetError(
            f"{path}: mask is {mask.shape[1]}x{mask.shape[0]}, expected the camera's {resolution[0]}x{resolution[1]}"
        )
    return mask


def labels_from_masks(
    points: NDArray[Any], masks: Sequence[NDArray[np.bool_]], intrinsics: NDArray[Any], extrinsics: NDArray[Any]
) -> NDArray[np.int32]:
    """``(N,)`` labels of world points: k where the point projects onto ``masks[k - 1]``, else 0.

    Pixels are ``floor(K · p_cam / z)`` (the release's projection); points behind the camera
    or outside the image get 0; where masks overlap the later object wins.
    """
    uv, z = project(np.asarray(points, float)[:, :3], intrinsics, extrinsics)
    labels = np.zeros(len(uv), np.int32)
    if not masks:
        return labels
    h, w = masks[0].shape
    px = np.floor(uv).astype(np.int64)
    inside = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    for k, mask in enumerate(masks, 1):
        hit = np.zeros(len(uv), bool)
        hit[inside] = mask[px[inside, 1], px[inside, 0]]
        labels[hit] = k
    return labels


def manual_segments_from_parsing_frames(
    frames: Sequence[int], lengths: Sequence[int], objects: Sequence[str]
) -> tuple[tuple[int, int], ...]:
    """Per object, its skill's ``(start, end)``: from its skill's first frame to the next motion's.

    The last skill runs to the end of the episode; the shortest episode's end is stored
    (the generation parse extends the last skill to each episode's own end).

    Raises:
        MalformedDatasetError: if the frames are not increasing or do not fit every episode.
    """
    f = [int(v) for v in frames]
    if f[0] < 0 or any(b <= a for a, b in zip(f[:-1], f[1:], strict=True)):
        raise MalformedDatasetError(f"parsing frames must be non-negative and strictly increasing, got {f}")
    shortest = int(min(lengths))
    if f[-1] >= shortest:
        raise MalformedDatasetError(
            f"parsing frame {f[-1]} (skill of {objects[-1]!r}) is past the end of the shortest episode "
            f"({shortest} frames)"
        )
    skills = []
    for k in range(len(objects)):
        start = f[2 * k + 1]
        end = f[2 * k + 2] if 2 * k + 2 < len(f) else shortest
        skills.append((start, end))
    return tuple(skills)


def _frame_of(index: int, ends: NDArray[np.int64]) -> str:
    episode = int(np.searchsorted(ends, index, side="right"))
    start = 0 if episode == 0 else int(ends[episode - 1])
    return f"episode {episode} frame {index - start}"


def _check_values(source: Path, key: str, array: NDArray[Any], ends: NDArray[np.int64]) -> None:
    """Refuse non-finite values, and positions (state, cloud xyz) farther than :data:`MAX_POSITION` from the base.

    The release's arrays hold metres in the robot's base frame (clouds cropped to the workspace);
    a NaN or an absurd coordinate would otherwise flow into the parse, the labels and every
    generated demo without an error.

    Raises:
        MalformedDatasetError: naming the key, the episode and frame, and the value.
    """
    bad = ~np.isfinite(array)
    if bad.any():
        first = np.argwhere(bad)[0]
        raise MalformedDatasetError(
            f"{source}: key {key!r} {_frame_of(int(first[0]), ends)} holds {array[tuple(first)]} "
            "(the release's arrays must be finite)"
        )
    if key == _ACTION_KEY:
        return  # deltas or absolute targets: the alignment check says whether they fit the states
    xyz = np.abs(array[..., :3])
    far = xyz > MAX_POSITION
    if far.any():
        first = np.argwhere(far)[0]
        raise MalformedDatasetError(
            f"{source}: key {key!r} {_frame_of(int(first[0]), ends)} has a position coordinate of "
            f"{array[tuple(first)]:.4g} m (more than {MAX_POSITION} m from the robot's base: not metres in its frame?)"
        )


def _read_array(group: zarr.Group, key: str, path: Path) -> NDArray[Any]:
    if key not in group:
        raise MissingKeyError(f"{path}: missing key {key!r} (a DemoGen-release dataset has data/state, data/action)")
    return np.asarray(group[key][...])


def _workspace(poses: NDArray[np.float64], labels: NDArray[np.int32], clouds: list, cfg: ImportConfig) -> Workspace:
    """Generation ranges around each object's mean source x-y, with footprint radii from its points."""
    centres = poses[:, :, :2]  # (E, K, 2)
    radii = []
    for k in range(len(cfg.objects)):
        spread = [np.linalg.norm(pts[labels[e] == k + 1, :2] - centres[e, k], axis=1) for e, pts in enumerate(clouds)]
        radii.append(float(np.percentile(np.concatenate(spread), 90)))
    radii = np.asarray(radii)
    if len(cfg.objects) > 1:
        # The source configurations themselves must not count as overlapping, or the
        # sampler would reject placements the demos show to be fine (the flowers go into
        # the vase): shrink the footprints to fit the closest pair of any source episode.
        gaps = [
            np.linalg.norm(centres[:, a] - centres[:, b], axis=1).min() / (radii[a] + radii[b])
            for a in range(len(radii))
            for b in range(a + 1, len(radii))
        ]
        radii *= min(1.0, 0.9 * min(gaps))
    side = 2.0 * cfg.generation_range
    return Workspace(
        tuple(
            ObjectRange(
                name,
                tuple(float(v) for v in centres[:, k].mean(0)),
                (side, side),
                0.0,
                radius=float(radii[k]),
            )
            for k, name in enumerate(cfg.objects)
        )
    )


def _write_generation_config(path: Path, segments: Sequence[tuple[int, int]]) -> None:
    body = ", ".join(f"[{s}, {e}]" for s, e in segments)
    path.write_text(
        "# Written by scripts/import_demogen.py: the release's parsing frames as skill ranges,\n"
        "# per object in object order.\n"
        f"manual_segments = [{body}]\n"
    )


def import_demogen(
    source: str | Path,
    masks: str | Path,
    objects: Sequence[str],
    parsing_frames: Sequence[int],
    out: str | Path,
    config: ImportConfig | None = None,
    overwrite: bool = False,
) -> ImportedDataset:
    """Convert a DemoGen-release dataset into this package's layout.

    Args:
        source: the release's ``.zarr``.
        masks: directory of ``<episode>/<object>.jpg`` first-frame masks.
        objects: mask names in object order.
        parsing_frames: motion/skill first frames, two per object.
        out: the ``.zarr`` to write; a ``<out stem>.generate.toml`` with the manual
            segments is written beside it (``scripts/generate.py --config``).
        config: the other settings; ``objects`` and ``parsing_frames`` override its own.
        overwrite: replace an existing ``out``.

    Returns:
        What was written.

    Raises:
        DatasetError: for a missing or malformed source, mask, or parsing frame, and for an
            object that no first-frame point falls on.
    """
    source, masks, out = Path(source), Path(masks), Path(out)
    base = config or ImportConfig(tuple(objects), tuple(parsing_frames))
    cfg = ImportConfig(**{**base.__dict__, "objects": tuple(objects), "parsing_frames": tuple(parsing_frames)})
    if not source.exists():
        raise DatasetError(f"{source}: no such dataset")
    try:
        group = zarr.open_group(str(source), mode="r")
    except Exception as err:
        raise DatasetError(f"{source}: not a readable zarr group ({type(err).__name__}: {err})") from None
    state = _read_array(group, _STATE_KEY, source).astype(np.float64)
    action = _read_array(group, _ACTION_KEY, source).astype(np.float64)
    clouds = _read_array(group, _CLOUD_KEY, source).astype(np.float32)
    ends = _read_array(group, keys.META_EPISODE_ENDS, source).astype(np.int64)
    t = len(state)
    for key, arr, shape in ((_STATE_KEY, state, (t, 7)), (_ACTION_KEY, action, (t, 7))):
        if arr.shape != shape:
            raise MalformedDatasetError(
                f"{source}: key {key!r} must be {shape} (position, 3 Euler angles, gripper), got {arr.shape}"
            )
    if clouds.ndim != 3 or len(clouds) != t or clouds.shape[2] not in (3, 6):
        raise MalformedDatasetError(f"{source}: key {_CLOUD_KEY!r} must be (T={t}, N, 3|6), got {clouds.shape}")
    if len(ends) == 0 or ends[-1] != t or np.any(np.diff(np.concatenate([[0], ends])) <= 0):
        raise MalformedDatasetError(
            f"{source}: key {keys.META_EPISODE_ENDS!r} must be strictly increasing and end at T={t}, "
            f"got {ends.tolist()}"
        )
    for key, arr in ((_STATE_KEY, state), (_ACTION_KEY, action), (_CLOUD_KEY, clouds)):
        _check_values(source, key, arr, ends)
    if clouds.shape[2] == 6 and clouds[..., 3:].max() > 1.0:
        clouds[..., 3:] /= 255.0  # the release stores 0..255; ours are in [0, 1]
    modes = ("delta", "absolute") if cfg.actions == "auto" else (cfg.actions,)
    shifts = ALIGNMENT_SHIFTS if cfg.action_shift is None else (cfg.action_shift,)
    if cfg.action_shift is None:
        alignment = detect_alignment(state, action, ends, modes, shifts, cfg.alignment_tolerance)
    else:  # given: measured and stored, never refused
        alignment = detect_alignment(state, action, ends, modes, shifts, np.inf)
    mode = alignment.mode
    agent_pos = agent_pos_from_state(state, cfg.euler_order)
    targets = absolute_actions(state, shift_actions(action, ends, alignment.shift, mode), mode, cfg.euler_order)

    starts = np.concatenate([[0], ends[:-1]])
    segments = manual_segments_from_parsing_frames(cfg.parsing_frames, ends - starts, cfg.objects)
    firsts, labels, poses = [], [], []
    for e, s in enumerate(starts):
        object_masks = [_read_mask(masks / str(e) / f"{name}.jpg", cfg.resolution) for name in cfg.objects]
        lab = labels_from_masks(clouds[s], object_masks, cfg.intrinsics, cfg.extrinsics)
        missing = [name for k, name in enumerate(cfg.objects, 1) if not np.any(lab == k)]
        if missing:
            raise DatasetError(
                f"{masks / str(e)}: no point of episode {e}'s first cloud projects onto the mask of {missing} "
                "(check the camera and the mask names)"
            )
        pts = clouds[s, :, :3].astype(np.float64)
        centre = np.stack([pts[lab == k, :2].mean(0) for k in range(1, len(cfg.objects) + 1)])
        poses.append(np.concatenate([centre, np.zeros((len(centre), 1)), np.tile([1.0, 0, 0, 0], (len(centre), 1))], 1))
        firsts.append(pts)
        labels.append(lab)
    poses_arr = np.stack(poses)
    workspace = _workspace(poses_arr, np.stack(labels), firsts, cfg)

    info = DatasetInfo(
        env_id=cfg.env_id,
        env_kwargs={},
        object_names=cfg.objects,
        camera_intrinsics=np.asarray(cfg.intrinsics, float),
        camera_extrinsics=np.asarray(cfg.extrinsics, float),
        camera_resolution=tuple(cfg.resolution),
    )
    writer = DemoWriter.create(out, info, overwrite=overwrite)
    writer.set_attr(keys.ATTR_WORKSPACES, {"generation": workspace.to_list()})
    writer.set_attr(keys.ATTR_MANUAL_SEGMENTS, [list(s) for s in segments])
    writer.set_attr(
        keys.ATTR_IMPORTED_FROM,
        {
            "source": str(source.resolve()),
            "masks": str(masks.resolve()),
            "parsing_frames": [int(v) for v in cfg.parsing_frames],
            "actions": mode,
            "action_shift": alignment.shift,
            "alignment_mean_miss_m": alignment.mean_miss,
            "alignment_misses_m": {f"{m} {k:+d}": v for (m, k), v in alignment.misses.items()},
            "euler_order": cfg.euler_order,
        },
    )
    writer.append_many(
        [
            Episode(
                point_cloud=clouds[s:e],
                agent_pos=agent_pos[s:e],
                action=targets[s:e],
                initial_object_poses=poses_arr[i],
                first_frame_labels=labels[i],
            )
            for i, (s, e) in enumerate(zip(starts, ends, strict=True))
        ]
    )
    config_path = out.with_name(out.name.removesuffix(".zarr") + ".generate.toml")
    _write_generation_config(config_path, segments)
    counts = np.array([[int(np.sum(lab == k)) for k in range(1, len(cfg.objects) + 1)] for lab in labels])
    return ImportedDataset(out, config_path, mode, segments, counts, alignment)


def main(argv: list[str] | None = None) -> int:
    """Command line of ``scripts/import_demogen.py``."""
    import argparse
    import json
    import sys

    from demogen_gym.exceptions import DemoGenError

    parser = argparse.ArgumentParser(description="Import source demos in the official DemoGen release's layout.")
    parser.add_argument("--source", required=True, help="the release's .zarr (data/state, data/action, ...)")
    parser.add_argument("--masks", required=True, help="directory of <episode>/<object>.jpg first-frame masks")
    parser.add_argument("--objects", nargs="+", required=True, help="mask names, in object order")
    parser.add_argument(
        "--parsing-frames",
        nargs="+",
        type=int,
        required=True,
        help="first frame of each segment: motion-1 skill-1 motion-2 skill-2 ... (two per object)",
    )
    parser.add_argument("--out", required=True, help="output .zarr (a <stem>.generate.toml is written beside it)")
    parser.add_argument("--generation-range", type=float, default=0.10, help="x-y half-width (m) per object")
    parser.add_argument("--actions", choices=("auto", "delta", "absolute"), default="auto")
    parser.add_argument(
        "--action-shift",
        type=int,
        default=None,
        help="k such that action[t+k] is the step from state[t] to state[t+1] (default: detected from the data)",
    )
    parser.add_argument(
        "--alignment-tolerance",
        type=float,
        default=ALIGNMENT_TOLERANCE,
        help="m: median miss of the next state within which a detected alignment is accepted",
    )
    parser.add_argument("--euler-order", default="XYZ", help="scipy Euler order of the state's angles")
    parser.add_argument("--intrinsics", default=None, help="JSON 3x3 K (default: the release's camera)")
    parser.add_argument("--extrinsics", default=None, help="JSON 4x4 world-from-camera, OpenCV axes")
    parser.add_argument("--resolution", type=int, nargs=2, default=None, metavar=("W", "H"))
    parser.add_argument("--overwrite", action="store_true")
    a = parser.parse_args(argv)

    def matrix(flag: str, text: str | None, default: NDArray[np.float64]) -> NDArray[np.float64]:
        if not text:
            return default.copy()
        try:
            return np.asarray(json.loads(text), float)
        except (ValueError, TypeError, RecursionError) as err:  # not JSON, ragged, not numbers, nested too deep
            what = "nested too deeply" if isinstance(err, RecursionError) else str(err)[:120]
            parser.error(f"{flag} {text[:60]!r}: expected a JSON matrix of numbers ({what})")

    try:
        config = ImportConfig(
            tuple(a.objects),
            tuple(a.parsing_frames),
            generation_range=a.generation_range,
            intrinsics=matrix("--intrinsics", a.intrinsics, RELEASE_INTRINSICS),
            extrinsics=matrix("--extrinsics", a.extrinsics, RELEASE_EXTRINSICS),
            resolution=tuple(a.resolution) if a.resolution else RELEASE_RESOLUTION,
            actions=a.actions,
            euler_order=a.euler_order,
            action_shift=a.action_shift,
            alignment_tolerance=a.alignment_tolerance,
        )
    except (ValueError, json.JSONDecodeError) as err:
        parser.error(str(err))
    try:
        result = import_demogen(a.source, a.masks, a.objects, a.parsing_frames, a.out, config, a.overwrite)
    except DemoGenError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"{result.path}: {len(result.labelled_points)} episodes, {result.alignment.describe()}")
    for name, (s, e), counts in zip(a.objects, result.manual_segments, result.labelled_points.T, strict=True):
        print(f"  {name!r}: skill from frame {s} to {e}; first-frame points per episode {counts.tolist()}")
    print(f"generate with: scripts/generate.py --source {result.path} --config {result.config_path} --n 100 --out ...")
    return 0

"""Arm identification: a linear model of where the arm really is, given the poses it was sent.

The paper's synthesis assumes the EE is where it was commanded; :mod:`.observation_synthesis`
refines that with a tracking response fitted to the one source. The source cannot tell how
the hand *turns* while it travels: a mocap-welded Sawyer tilts by a few degrees with the
direction and speed of its motion, and the source shows that tilt only along its own motion,
so in a re-planned motion the replayed (or response) orientation is 3-4 degrees off the hand
the simulator shows (``benchmarks/tracking_models.py``) — about 8 mm at the far side of
MetaWorld's hand, most of whose points are the hand's.

Identification fits the arm once, from a few open-loop executions of target sequences on the
robot (a calibration run: in simulation, replays; on a real arm, minutes of motion with the
scene left alone), and predicts the observed pose of any target sequence:

* position ``o_t = W_p^T φ_t`` and orientation ``q_t = exp(W_r^T φ_t) ⊗ Â_t`` (a world-frame
  rotation vector applied to the current target orientation),
* with features ``φ_t``: the last ``taps`` target positions (held at the first frame), their
  orientations relative to the current target's (rotation vectors), the gripper command and
  a constant, each standardised; the weights are ridge least squares.

Linear in the recent targets, it holds the tracking response (a delay and lags) and, through
the absolute positions, a workspace-dependent offset to first order. It does not know the
scene: contacts (a hand pressing on a peg) stay in its residual.

What it misses at the source's own configuration the source shows: synthesis adds the
source's residual (observed minus predicted, at the source frame), weighted by
``exp(-d² / 2ρ²)`` with ``d`` the distance between the new target and the source's at that
frame. At ``d = 0`` the source comes back exactly; far away the model stands alone. The
reach ``ρ``, one for the position and one for the orientation, is fitted on the calibration
runs themselves: how well one run's residual at a frame predicts another's at the same frame,
against the distance between their targets (:func:`fit_residual_reach`). Without it, DP3 on
PickCube failed near the source (0/2 at the source's own configuration) where the paper's
synthesis succeeds, while succeeding far from it where the paper's fails.

Pure numpy; the calibration run itself is at the simulator's edge
(``scripts/identify_arm.py``).
"""

from __future__ import annotations

import json
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from demogen_gym.data.safe_io import write_text_atomic
from demogen_gym.exceptions import ConfigError

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

__all__ = [
    "ArmModel",
    "ArmPredictor",
    "DEFAULT_TAPS",
    "arm_features",
    "fit_arm_model",
    "load_arm_model",
    "save_arm_model",
]

DEFAULT_TAPS = 20
"""Targets the model looks back over (MetaWorld's response settles within ~15 steps)."""
REACH_GRID = (0.0, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32, math.inf)
"""Reaches (m) :func:`fit_residual_reach` chooses from: 0 drops the source residual, inf keeps it whole."""
_REACH_TIE = 1e-3
DEFAULT_RIDGE = 1e-3
"""Ridge weight on the standardised features, relative to the number of frames."""
_FORMAT = "demogen-arm-model-v1"


def _rotation_type() -> type[Rotation]:
    from scipy.spatial.transform import Rotation  # on first use: scipy.spatial is most of the start-up

    return Rotation


def _rotations(quats_wxyz: NDArray[np.float64]) -> Rotation:
    return _rotation_type().from_quat(np.asarray(quats_wxyz, float)[..., [1, 2, 3, 0]])


def _wxyz(r: Rotation) -> NDArray[np.float64]:
    q = r.as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


def arm_features(
    positions: NDArray[np.float64], quats: NDArray[np.float64], grip: NDArray[np.float64], taps: int
) -> NDArray[np.float64]:
    """``(T, 6 * taps - 2)`` raw features of one target sequence (see the module docstring).

    Args:
        positions: ``(T, 3)`` target positions.
        quats: ``(T, 4)`` target orientations, w, x, y, z.
        grip: ``(T,)`` gripper command, 1 closed and 0 open.
        taps: targets looked back over.
    """
    n = len(positions)
    back = [np.maximum(np.arange(n) - i, 0) for i in range(taps)]
    current = _rotations(quats)
    pos = [positions[b] for b in back]
    turn = [(_rotations(quats[b]) * current.inv()).as_rotvec() for b in back[1:]]
    return np.concatenate([*pos, *turn, np.asarray(grip, float)[:, None]], axis=1)


class ArmPredictor(ABC):
    """An arm model: where the arm is, given the poses it was sent (what observation synthesis asks of one).

    A subclass predicts (:class:`ArmModel`, identified from calibration runs;
    :class:`~demogen_gym.robots.arm_simulation.SimulatedArm`, the robot's simulated twin); the
    source-residual half is shared: synthesis adds the source's residual (observed minus
    predicted at the source frame) back, weighted by ``exp(-d² / 2ρ²)`` in the distance of
    the new target from the source's (:func:`reach_weight`; see the module docstring), with
    the subclass's reaches ``reach_position`` and ``reach_rotation``.
    """

    env_id: str
    """The env the model is of ("" if unknown): generation refuses a source of another env."""
    reach_position: float
    reach_rotation: float

    @abstractmethod
    def predict(
        self, positions: NDArray[np.float64], quats: NDArray[np.float64], grip: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Observed EE positions ``(T, 3)`` and orientations ``(T, 4)`` (w, x, y, z) of one target sequence.

        ``grip`` ``(T,)`` is the gripper command, 1 closed and 0 open.
        """

    def residual(
        self,
        positions: NDArray[np.float64],
        quats: NDArray[np.float64],
        grip: NDArray[np.float64],
        observed_positions: NDArray[np.float64],
        observed_quats: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """``(T, 6)``: observed minus predicted, position (m) and world-frame rotation vector (rad)."""
        p, q = self.predict(positions, quats, grip)
        turn = (_rotations(observed_quats) * _rotations(q).inv()).as_rotvec()
        return np.concatenate([np.asarray(observed_positions, float) - p, turn], axis=1)

    def correct(
        self,
        positions: NDArray[np.float64],
        quats: NDArray[np.float64],
        residual: NDArray[np.float64],
        distance: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Predicted positions and orientations plus ``residual`` ``(T, 6)`` weighted by the reaches at ``distance``."""
        w_p = reach_weight(distance, self.reach_position)[:, None]
        w_r = reach_weight(distance, self.reach_rotation)[:, None]
        turned = _rotation_type().from_rotvec(w_r * residual[:, 3:]) * _rotations(quats)
        return positions + w_p * residual[:, :3], _wxyz(turned)


@dataclass(frozen=True, eq=False)  # arrays inside: equal only to itself
class ArmModel(ArmPredictor):
    """An identified arm: observed EE pose as a linear function of the recent targets.

    Attributes:
        taps: targets looked back over.
        mean: ``(F,)`` feature means (standardisation).
        scale: ``(F,)`` feature scales.
        weights: ``(F + 1, 6)`` ridge weights from the standardised features and a constant
            to the position (3) and the orientation's rotation vector from the target (3).
        frames: calibration frames it was fitted on.
        residual_mm: mean position error on them.
        residual_deg: mean orientation error on them.
        source: where the calibration came from, for the record.
        env_id: the env it was identified in ("" if unknown): generation refuses a source
            of another env.
        reach_position: the reach (m) of the source's position residual (module docstring);
            0 leaves it out, inf keeps it whole.
        reach_rotation: the same for the orientation residual.
    """

    taps: int
    mean: NDArray[np.float64]
    scale: NDArray[np.float64]
    weights: NDArray[np.float64]
    frames: int = 0
    residual_mm: float = math.nan
    residual_deg: float = math.nan
    source: str = ""
    env_id: str = ""
    reach_position: float = 0.0
    reach_rotation: float = 0.0

    def _design(self, positions: NDArray[np.float64], quats: NDArray[np.float64], grip: NDArray[np.float64]):
        x = (arm_features(positions, quats, grip, self.taps) - self.mean) / self.scale
        return np.concatenate([x, np.ones((len(x), 1))], axis=1)

    def predict(
        self, positions: NDArray[np.float64], quats: NDArray[np.float64], grip: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Observed EE positions ``(T, 3)`` and orientations ``(T, 4)`` (w, x, y, z) of one target sequence."""
        y = self._design(np.asarray(positions, float), np.asarray(quats, float), grip) @ self.weights
        turned = _rotation_type().from_rotvec(y[:, 3:]) * _rotations(quats)
        return y[:, :3], _wxyz(turned)


def reach_weight(distance: NDArray[np.float64], reach: float) -> NDArray[np.float64]:
    """``exp(-d² / 2ρ²)``; 0 everywhere for ``ρ = 0`` but at ``d = 0``, 1 everywhere for ``ρ = inf``."""
    d = np.asarray(distance, float)
    if math.isinf(reach):
        return np.ones_like(d)
    if reach <= 0:
        return (d == 0).astype(float)
    return np.exp(-0.5 * (d / reach) ** 2)


def fit_residual_reach(
    residuals: Sequence[NDArray[np.float64]], positions: Sequence[NDArray[np.float64]]
) -> tuple[float, float]:
    """The reaches of :data:`REACH_GRID` under which one run's residual best predicts another's.

    For every ordered pair of runs of equal length and every frame, ``r_j(t)`` is predicted by
    ``w(|p_i(t) - p_j(t)|) r_i(t)``; each reach (position, orientation) is the grid value of
    least mean squared error (within 0.1 % of it, the shortest). Runs of one source's plans
    share a frame layout, so frame ``t`` is the same phase of the task in each. No pair:
    reaches 0 (the model alone).
    """
    pairs = [
        (i, j)
        for i in range(len(residuals))
        for j in range(len(residuals))
        if i != j and len(residuals[i]) == len(residuals[j])
    ]
    if not pairs:
        return 0.0, 0.0
    d = np.concatenate([np.linalg.norm(positions[i] - positions[j], axis=1) for i, j in pairs])
    ri = np.concatenate([residuals[i] for i, _ in pairs])
    rj = np.concatenate([residuals[j] for _, j in pairs])
    best = []
    for part in (slice(0, 3), slice(3, 6)):
        errors = [
            float(np.mean(np.sum((rj[:, part] - reach_weight(d, r)[:, None] * ri[:, part]) ** 2, axis=1)))
            for r in REACH_GRID
        ]
        # Near-ties go to the shorter reach (less of the source's own residual): noise that
        # transfers between no runs must not earn a reach by a rounding-sized gain.
        e = np.asarray(errors)
        best.append(REACH_GRID[int(np.flatnonzero(e <= e.min() * (1 + _REACH_TIE))[0])])
    return best[0], best[1]


def fit_arm_model(
    targets: Sequence[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]],
    observed: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]],
    taps: int = DEFAULT_TAPS,
    ridge: float = DEFAULT_RIDGE,
    source: str = "",
    env_id: str = "",
    source_residual: bool = True,
) -> ArmModel:
    """Fit the model to calibration executions.

    Args:
        targets: per execution ``(positions (T, 3), quats (T, 4), grip (T,))`` sent.
        observed: per execution ``(positions (T, 3), quats (T, 4))`` measured *before* each
            target was sent (the observation the policy sees with it).
        taps: targets looked back over.
        ridge: ridge weight on the standardised features, relative to the frame count.
        source: a note of where the calibration came from.
        env_id: the env the runs were made in.
        source_residual: fit the reaches of the source residual (:func:`fit_residual_reach`);
            False leaves them 0 (the model alone).

    Raises:
        ConfigError: for no executions, mismatched lengths, or fewer frames than features.
    """
    if not targets or len(targets) != len(observed):
        raise ConfigError(
            f"arm identification needs matching target and observation runs, got {len(targets)} and {len(observed)}"
        )
    if taps < 1:
        raise ConfigError(f"arm identification taps must be >= 1, got {taps}")
    xs, ys = [], []
    for i, ((p, q, g), (op, oq)) in enumerate(zip(targets, observed, strict=True)):
        if not (len(p) == len(q) == len(g) == len(op) == len(oq)):
            raise ConfigError(f"arm identification run {i}: targets and observations differ in length")
        xs.append(arm_features(np.asarray(p, float), np.asarray(q, float), np.asarray(g, float), taps))
        rot = (_rotations(oq) * _rotations(q).inv()).as_rotvec()
        ys.append(np.concatenate([np.asarray(op, float), rot], axis=1))
    x, y = np.concatenate(xs), np.concatenate(ys)
    if len(x) <= x.shape[1]:
        raise ConfigError(f"arm identification has {len(x)} frames for {x.shape[1]} features: record more runs")
    mean, scale = x.mean(0), x.std(0)
    scale = np.where(scale > 1e-9, scale, 1.0)  # constant features (a task that never turns) drop out
    z = np.concatenate([(x - mean) / scale, np.ones((len(x), 1))], axis=1)
    reg = ridge * len(x) * np.eye(z.shape[1])
    reg[-1, -1] = 0.0  # the constant is not shrunk
    weights = np.linalg.solve(z.T @ z + reg, z.T @ y)
    model = ArmModel(taps, mean, scale, weights, frames=len(x), source=source, env_id=env_id)
    residuals = [
        model.residual(np.asarray(p, float), np.asarray(q, float), np.asarray(g, float), op, oq)
        for (p, q, g), (op, oq) in zip(targets, observed, strict=True)
    ]
    reach_p, reach_r = (
        fit_residual_reach(residuals, [np.asarray(p, float) for p, _, _ in targets]) if source_residual else (0.0, 0.0)
    )
    r = np.concatenate(residuals)
    # The same model with what its fit measured on the calibration runs, for the record.
    return replace(
        model,
        residual_mm=1000 * float(np.linalg.norm(r[:, :3], axis=1).mean()),
        residual_deg=float(np.degrees(np.linalg.norm(r[:, 3:], axis=1)).mean()),
        reach_position=reach_p,
        reach_rotation=reach_r,
    )


def save_arm_model(model: ArmModel, path: str | Path) -> Path:
    """Write ``model`` as JSON (atomically)."""
    doc = {
        "format": _FORMAT,
        "taps": model.taps,
        "mean": model.mean.tolist(),
        "scale": model.scale.tolist(),
        "weights": model.weights.tolist(),
        "frames": model.frames,
        "residual_mm": model.residual_mm,
        "residual_deg": model.residual_deg,
        "source": model.source,
        "env_id": model.env_id,
        # JSON has no infinity: a reach that keeps the residual whole is null.
        "reach_position": None if math.isinf(model.reach_position) else model.reach_position,
        "reach_rotation": None if math.isinf(model.reach_rotation) else model.reach_rotation,
    }
    return write_text_atomic(path, json.dumps(doc))


def load_arm_model(path: str | Path) -> ArmModel:
    """Read a model written by :func:`save_arm_model`.

    Raises:
        ConfigError: naming the file and what is wrong with it.
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: arm model file not found (write one with scripts/identify_arm.py)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(f"{p}: not an arm model JSON file ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
        raise ConfigError(f"{p}: not an arm model (expected format {_FORMAT!r})")
    try:
        taps = int(doc["taps"])
        mean, scale, weights = (np.asarray(doc[k], float) for k in ("mean", "scale", "weights"))
    except (KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"{p}: arm model key missing or malformed ({e})") from None
    features = 6 * taps - 2
    if taps < 1 or mean.shape != (features,) or scale.shape != (features,) or weights.shape != (features + 1, 6):
        raise ConfigError(
            f"{p}: arm model arrays do not match taps={taps} (expected mean/scale ({features},), "
            f"weights ({features + 1}, 6); got {mean.shape}, {scale.shape}, {weights.shape})"
        )
    if not (np.isfinite(mean).all() and np.isfinite(scale).all() and np.isfinite(weights).all()) or (scale <= 0).any():
        raise ConfigError(f"{p}: arm model has non-finite weights or non-positive scales")
    reaches = []
    for key in ("reach_position", "reach_rotation"):
        value = doc.get(key, 0.0)
        value = math.inf if value is None else value
        if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 0:
            raise ConfigError(f"{p}: arm model {key} must be a non-negative number or null, got {value!r}")
        reaches.append(float(value))
    return ArmModel(
        taps,
        mean,
        scale,
        weights,
        reach_position=reaches[0],
        reach_rotation=reaches[1],
        frames=int(doc.get("frames", 0)),
        residual_mm=float(doc.get("residual_mm", math.nan)),
        residual_deg=float(doc.get("residual_deg", math.nan)),
        source=str(doc.get("source", "")),
        env_id=str(doc.get("env_id", "")),
    )

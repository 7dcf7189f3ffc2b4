"""Pictures of demonstrations and of evaluation reports.

Demonstrations: point clouds at key frames, coloured by label, with the EE path. Evaluation
reports: success per object position (:func:`plot_success_map`).

Example:
    >>> from demogen_gym.learning.visualize import plot_episode
    >>> plot_episode("data/source/pick_cube.zarr", episode=0, out="pick_cube.png")  # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from demogen_gym.data.dataset import DemoDataset, Episode, load_dataset  # noqa: E402
from demogen_gym.data.layout import SINGLE_ARM, Layout  # noqa: E402
from demogen_gym.envs.rendering import ROBOT_COLOUR, label_colours, object_colours  # noqa: E402

if TYPE_CHECKING:
    from demogen_gym.learning.evaluation import EvalReport

__all__ = ["plot_episode", "plot_generation", "plot_success_map", "key_frames", "label_colours"]

_ROBOT_COLOUR = ROBOT_COLOUR
_OBJECT_COLOURS = object_colours()


def key_frames(episode: Episode, count: int = 4, layout: Layout = SINGLE_ARM) -> list[int]:
    """First and last frame plus the frames where the hand closes or opens (``layout``'s), up to ``count``."""
    grip = layout.closed(episode.action)
    changes = [int(i) + 1 for i in np.flatnonzero(grip[1:] != grip[:-1])]
    frames = sorted({0, *changes, episode.length - 1})
    if len(frames) < count:
        frames = sorted(set(frames) | set(np.linspace(0, episode.length - 1, count).astype(int).tolist()))
    if len(frames) > count:
        keep = np.linspace(0, len(frames) - 1, count).round().astype(int)
        frames = [frames[i] for i in keep]
    return frames


def plot_episode(
    dataset: str | Path | DemoDataset, episode: int = 0, out: str | Path = "demo.png", frames: int = 4
) -> Path:
    """Save a PNG of one episode: one 3-D panel per key frame.

    Points are coloured by their label (per-frame labels when the dataset has them, the
    first-frame labels otherwise for frame 0 and grey later); the EE path is drawn in
    every panel with the current EE position marked.

    Returns:
        The path written.
    """
    ds = dataset if isinstance(dataset, DemoDataset) else load_dataset(dataset)
    ep = ds.episode(episode)
    closed = ds.info.action_layout.closed(ep.action)
    picks = key_frames(ep, frames, ds.info.action_layout)
    ee = ep.agent_pos[:, :3]
    allpts = np.concatenate([ep.point_cloud[picks].reshape(-1, ep.point_cloud.shape[2])[:, :3], ee])
    lo, hi = allpts.min(0), allpts.max(0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2 + 0.02

    fig = plt.figure(figsize=(4.2 * len(picks), 4.4))
    for j, t in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), j + 1, projection="3d")
        pts = ep.point_cloud[t]
        if ep.point_labels is not None:
            colours = label_colours(ep.point_labels[t])
        elif t == 0:
            colours = label_colours(ep.first_frame_labels)
        else:
            colours = np.tile(_ROBOT_COLOUR, (len(pts), 1))
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=colours, s=2, depthshade=False)
        ax.plot(ee[:, 0], ee[:, 1], ee[:, 2], color="black", lw=1)
        ax.scatter(*ee[t], color="magenta", s=30, marker="*")
        grip = "closed" if closed[t] else "open"
        ax.set_title(f"frame {t}/{ep.length - 1} (gripper {grip})", fontsize=9)
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
            setter(c - half, c + half)
        ax.view_init(elev=28, azim=-60)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
    names = ", ".join(f"{n} ({k + 1})" for k, n in enumerate(ds.info.object_names))
    fig.suptitle(
        f"{ds.info.env_id} — episode {episode} (seed {ep.seed}); objects: {names}; EE path in black", fontsize=10
    )
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


_STAGE_COLOURS = ("tab:blue", "tab:orange", "tab:green")  # to-do, doing, done


def _draw_parse(ax: plt.Axes, src: DemoDataset) -> None:
    """Overlay the source's parse on its top view: EE path by segment, as generation sees it."""
    from demogen_gym.data import keys
    from demogen_gym.generation.dataset_io import source_from_dataset
    from demogen_gym.generation.parsing import parse_segments

    source = source_from_dataset(src, 0)
    manual = src.attrs.get(keys.ATTR_MANUAL_SEGMENTS)  # an imported source's hand-given parse
    segments = parse_segments(
        source,
        float(src.attrs.get(keys.ATTR_PARSE_DISTANCE, 0.05)),
        manual=None if manual is None else [tuple(r) for r in manual],
        metric=str(src.attrs.get(keys.ATTR_PARSE_METRIC, "centre")),
    )
    ee = source.agent_pos[:, :2]
    for seg in segments:
        colour = _ROBOT_COLOUR if seg.obj is None else _OBJECT_COLOURS[seg.obj % len(_OBJECT_COLOURS)]
        part = ee[seg.start : min(seg.end + 1, len(ee))]
        ax.plot(part[:, 0], part[:, 1], color=colour, lw=3 if seg.kind == "skill" else 1.5)


def plot_generation(
    source: str | Path | DemoDataset,
    generated: str | Path | DemoDataset,
    out: str | Path,
    episodes: tuple[int, ...] = (0, 1, 2),
    report: dict | None = None,
) -> Path:
    """Save a PNG comparing the source demo with generated ones, seen from above.

    The first panel is the source: its first cloud coloured by label and its EE path. Then
    one panel per generated episode: its first (synthetic) cloud, its EE path coloured by
    the stage of the first object (to-do / doing / done) and its target object positions
    (crosses). The last panel shows every target position over the generation range,
    green where the in-sim validation (``report``) succeeded and red where it failed.

    Returns:
        The path written.
    """
    from demogen_gym.data import keys

    src = source if isinstance(source, DemoDataset) else load_dataset(source)
    gen = generated if isinstance(generated, DemoDataset) else load_dataset(generated)
    episodes = tuple(i for i in episodes if i < gen.num_episodes)
    names = src.info.object_names
    fig, axes = plt.subplots(1, len(episodes) + 2, figsize=(4.0 * (len(episodes) + 2), 4.2))

    def draw(ax, ep, title, stages=None, target=None):
        pts = ep.point_cloud[0]
        ax.scatter(pts[:, 0], pts[:, 1], c=label_colours(ep.first_frame_labels), s=2)
        ee = ep.agent_pos[:, :2]
        if stages is None:
            ax.plot(ee[:, 0], ee[:, 1], color="black", lw=1)
        else:
            ax.scatter(ee[:, 0], ee[:, 1], c=[_STAGE_COLOURS[int(s)] for s in stages[:, 0]], s=6)
        if target is not None:
            ax.scatter(target[:, 0], target[:, 1], marker="x", color="red", s=60)
        ax.set_title(title, fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x")
        ax.set_ylabel("y")

    draw(axes[0], src.episode(0), "source: parse (motion grey, skill = object colour)")
    _draw_parse(axes[0], src)
    for ax, i in zip(axes[1:], episodes, strict=False):
        ep = gen.episode(i)
        draw(
            ax,
            ep,
            f"generated {i} (EE: to-do/doing/done)",
            ep.step_extras.get(keys.DATA_OBJECT_STAGES.split("/", 1)[1]),
            ep.extras.get(keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]),
        )
    ax = axes[-1]
    targets = gen.meta[keys.META_TARGET_OBJECT_POSES]
    ok = None
    if report is not None:
        ok = {e["episode"]: e["success"] for e in report["per_episode"]}
    for k, name in enumerate(names):
        colours = ["tab:gray" if ok is None else ("tab:green" if ok.get(i) else "tab:red") for i in range(len(targets))]
        ax.scatter(targets[:, k, 0], targets[:, k, 1], c=colours, s=10, marker="os^"[k % 3], label=name)
    ax.scatter(*src.episode(0).initial_object_poses[:, :2].T, marker="*", color="black", s=120, label="source")
    ax.legend(fontsize=7)
    title = "targets" if report is None else f"targets: {report['successes']}/{report['episodes']} succeed in sim"
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    fig.suptitle(f"{src.info.env_id}: source vs generated (top view)", fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# --- evaluation reports -----------------------------------------------------------
def _cell_edges(low: float, high: float, k: int) -> NDArray[np.float64]:
    """Edges of ``k`` cells centred on ``linspace(low, high, k)`` (the grid points), half a step past each end."""
    if k == 1 or high <= low:
        half = max((high - low) / 2, 0.01)  # a zero-width range still gets a visible cell
        mid = (low + high) / 2
        return np.array([mid - half, mid + half]) if k == 1 else np.linspace(mid - half, mid + half, k + 1)
    step = (high - low) / (k - 1)
    return np.linspace(low - step / 2, high + step / 2, k + 1)


def plot_success_map(report: EvalReport, out: str | Path) -> Any:
    """Success per object position, one panel per object, written to ``out`` (PNG).

    In grid mode each panel colours the object's ``K x K`` cells by success rate (red 0 to
    green 1, the rate written in the cell); with random configurations each panel scatters
    the object's x-y per episode, green for success and red for failure. The dashed
    rectangle is the evaluation range.

    Returns:
        The (closed) matplotlib figure: ``len(fig.axes)`` panels plus one colour bar in grid mode.
    """
    from matplotlib.patches import Rectangle

    objects = report.workspace
    fig, axes = plt.subplots(1, len(objects), figsize=(4.5 * len(objects) + (1 if report.grid else 0), 4.8))
    axes = np.atleast_1d(axes)
    ok = np.array([r.success for r in report.results])
    mesh = None
    for ax, obj in zip(axes, objects, strict=True):
        name = obj["name"]
        (cx, cy), (sx, sy) = obj["center"], obj["size"]
        lo, hi = np.array([cx - sx / 2, cy - sy / 2]), np.array([cx + sx / 2, cy + sy / 2])
        if report.grid:
            k = report.grid
            rates = np.asarray(report.cell_success_rate, float)
            xe, ye = _cell_edges(lo[0], hi[0], k), _cell_edges(lo[1], hi[1], k)
            # pcolormesh wants rows along y: the [i, j] (x, y) table transposed.
            mesh = ax.pcolormesh(xe, ye, rates.T, cmap="RdYlGn", vmin=0.0, vmax=1.0, edgecolors="white")
            # Rates are written in cells wide enough to hold them (a 1-cm-wide range would overprint).
            labelled = min(np.diff(xe).min(), np.diff(ye).min()) >= 0.03
            for i in range(k if labelled else 0):
                for j in range(k):
                    label = "-" if np.isnan(rates[i, j]) else f"{rates[i, j]:.0%}"
                    ax.text(
                        (xe[i] + xe[i + 1]) / 2, (ye[j] + ye[j + 1]) / 2, label, ha="center", va="center", fontsize=7
                    )
            view_lo, view_hi = np.array([xe[0], ye[0]]), np.array([xe[-1], ye[-1]])
        else:
            xy = np.array([r.object_poses[name][:2] for r in report.results])
            ax.scatter(xy[~ok, 0], xy[~ok, 1], c="tab:red", marker="x", s=40, label=f"failure ({(~ok).sum()})")
            ax.scatter(xy[ok, 0], xy[ok, 1], c="tab:green", marker="o", s=40, label=f"success ({ok.sum()})")
            view_lo, view_hi = lo, hi
        ax.add_patch(Rectangle(tuple(lo), sx, sy, fill=False, ls="--", color="grey", label="evaluation range"))
        margin = 0.05
        ax.set_xlim(view_lo[0] - margin, view_hi[0] + margin)
        ax.set_ylim(view_lo[1] - margin, view_hi[1] + margin)
        ax.set_xlabel(f"{name} x (m)")
        ax.set_ylabel(f"{name} y (m)")
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=9)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize=7)  # below: never over a point
    mode = f"{report.grid} x {report.grid} grid" if report.grid else "random configurations"
    fig.suptitle(
        f"{report.env_id} - {report.policy}: success {report.success_rate:.0%} of {report.episodes} ({mode})",
        fontsize=9,
    )
    if mesh is not None:
        fig.colorbar(mesh, ax=list(axes), label="success rate", shrink=0.8)
    else:
        fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return fig

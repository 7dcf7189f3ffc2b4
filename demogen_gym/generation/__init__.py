"""The DemoGen generation core: pure numpy/scipy, no simulator imports.

One module per concept of the paper:

* :mod:`~demogen_gym.generation.source` — the typed records (source demo, segments, targets);
* :mod:`~demogen_gym.generation.parsing` — source → alternating motion / skill segments;
* :mod:`~demogen_gym.generation.motion_planning` — SE(3) interpolation and OMPL RRT-Connect;
* :mod:`~demogen_gym.generation.action_adaptation` — skills transformed with their object,
  motions re-planned between them;
* :mod:`~demogen_gym.generation.observation_synthesis` — proprio and point clouds by
  segment-and-transform;
* :mod:`~demogen_gym.generation.target_configurations` — grid / random targets, perturbation,
  nearest-source choice;
* :mod:`~demogen_gym.generation.pipeline` — :func:`generate` / :func:`generate_batch`, the whole thing
  (batched over the targets of a source where the config allows).

Example:
    >>> from demogen_gym.data.dataset import load_dataset  # doctest: +SKIP
    >>> from demogen_gym.generation import generate, random_targets, save_demos  # doctest: +SKIP
    >>> source = load_dataset("source.zarr")  # doctest: +SKIP
    >>> targets = random_targets(workspace_from_dataset(source, "generation"), 100, seed=0)  # doctest: +SKIP
    >>> save_demos(generate(source, targets), "generated.zarr", like=source)  # doctest: +SKIP
"""

from demogen_gym.generation.dataset_io import save_demos, workspace_from_dataset
from demogen_gym.generation.pipeline import (
    GenerationConfig,
    config_for_dataset,
    generate,
    generate_batch,
    generate_one,
)
from demogen_gym.generation.source import GeneratedDemo, Segment, SourceDemo
from demogen_gym.generation.target_configurations import grid_targets, perturb_targets, random_targets

__all__ = [
    "GenerationConfig",
    "GeneratedDemo",
    "Segment",
    "SourceDemo",
    "config_for_dataset",
    "generate",
    "generate_batch",
    "generate_one",
    "grid_targets",
    "perturb_targets",
    "random_targets",
    "save_demos",
    "workspace_from_dataset",
]

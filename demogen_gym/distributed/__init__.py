"""Layer 2, scale-out on Ray.

The worker pools of ``--workers N`` (:mod:`.cluster`) and the watchdog that ends a local Ray
when its driver dies (:mod:`.watchdog`).

The names of :mod:`.cluster` are importable from here (``demogen_gym.distributed.start_ray``).
"""

from demogen_gym.distributed.cluster import (
    INSTALL_RAY,
    MAX_RESTARTS,
    actor_pool,
    add_worker_args,
    start_ray,
    uses_ray,
)

__all__ = ["INSTALL_RAY", "MAX_RESTARTS", "add_worker_args", "uses_ray", "start_ray", "actor_pool"]

"""Layer 0, data: keys, layouts, datasets, safe writing and held-out configurations.

The data keys (:mod:`.keys`), action/proprio layouts (:mod:`.layout`), the zarr datasets
(:mod:`.dataset`), crash-safe file writing (:mod:`.safe_io`) and the held-out evaluation
configurations (:mod:`.held_out`).

Builds on :mod:`demogen_gym.geometry` only; no simulator.
"""

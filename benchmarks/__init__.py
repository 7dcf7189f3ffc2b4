"""The benchmark scripts, as a package.

Each module is a script that measures one thing and writes its figures to
``benchmarks/results/<topic>/``, its sections to its page ``benchmarks/results/<script>.md`` and
their entries to the index ``benchmarks/RESULTS.md`` (through :mod:`benchmarks._results`); they
share the library's helpers (``demogen_gym``) rather than copies of them. ``run_all.py`` reruns
them; the one-off studies are in ``studies/``. Both ways of running one work from the repository root::

    python benchmarks/env_speed.py --steps 200
    python -m benchmarks.env_speed --steps 200

Run as a file, a script first puts the repository root on ``sys.path`` so that
``benchmarks._results`` imports the same way in both cases.
"""

"""One-off studies: scripts that answered one question once, each in its own folder.

A study is not rerun by ``benchmarks/run_all.py``: it read finished artefacts (the sim table's
cells and checkpoints, a generated dataset) at one commit to explain a figure. Each folder holds
the script, its result files and a README.md with the question, the answer and its figures, the
command to rerun it and the commit it last ran at; a rerun rewrites the README's generated
section (:func:`benchmarks._results.write_section` on the README). Both ways of running one work
from the repository root::

    python studies/failure_stages/failure_stages.py --report-only
    python -m studies.failure_stages.failure_stages --report-only
"""

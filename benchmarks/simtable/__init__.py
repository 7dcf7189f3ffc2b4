"""The pieces of ``benchmarks/sim_table.py`` (the entry point), split by concern.

* :mod:`simtable.core`: the plan (tasks, settings, seeds, budgets), the identities and config
  hashes, the data cache, the cell files and running cells (in parallel processes too);
* :mod:`simtable.report`: the section (its page and the index's headline) and the budget-study
  plot, written from the cell files alone.

The package is not called ``sim_table`` so that it cannot be confused with the entry-point
module of that name, and the committed results live under ``benchmarks/results/sim_table/``.
"""

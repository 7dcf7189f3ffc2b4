"""Study: the synthetic-observation gap against the target's distance from the source (see README.md)."""

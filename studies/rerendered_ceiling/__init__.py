"""Study: the re-rendering ceiling of the synthesis (see README.md)."""

"""Study: where the headline table's policies fail (see README.md)."""

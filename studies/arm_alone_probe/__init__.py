"""Study: the identified arm without the source residual, as a table cell (see README.md)."""

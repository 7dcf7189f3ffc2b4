"""Task environments: the eight DemoGen simulation tasks on MetaWorld's Sawyer."""

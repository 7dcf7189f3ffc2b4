"""Study: what a mismatched twin of the arm costs the policy (see README.md)."""

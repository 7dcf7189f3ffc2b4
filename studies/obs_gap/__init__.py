"""Study: how a trained policy reacts to the gap between synthetic and real observations (see README.md)."""

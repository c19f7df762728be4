"""Baselines reported beside the planners (behaviour cloning)."""

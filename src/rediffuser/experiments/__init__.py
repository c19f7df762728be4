"""Experiment pipelines that reproduce the paper's tables and figures end to end."""

"""Sampling-side rules: skill grid, selection, filtering and repulsion labels."""

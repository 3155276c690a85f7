"""Synthetic gym-mirror scenes with ground truth."""

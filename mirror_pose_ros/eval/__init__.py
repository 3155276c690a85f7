"""Accuracy metrics and the synthetic benchmark."""

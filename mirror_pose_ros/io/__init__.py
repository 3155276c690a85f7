"""Annotation folders, result files and recorded captures."""

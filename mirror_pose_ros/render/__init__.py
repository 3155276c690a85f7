"""Pictures of fitted runs."""

"""Fitting SMPL bodies to a person and their reflection."""

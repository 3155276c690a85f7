"""SMPL-format body models: loading, skinning, keypoints."""

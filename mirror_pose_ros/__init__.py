"""3D human pose from a person and their mirror reflection (Fang et al., CVPR 2021)."""

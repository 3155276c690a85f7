"""Mirror and camera geometry: planes, vanishing points, intrinsics, roles."""

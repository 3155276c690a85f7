"""Focal length and intrinsics from orthogonal vanishing points.

Zero skew, square pixels. A vanishing point v ~ K d of direction d; two orthogonal
directions give, with the principal point c,

    f^2 = -((x0 - cx w0)(x1 - cx w1) + (y0 - cy w0)(y1 - cy w1)) / (w0 w1),

i.e. f^2 = -(v0 - c) . (v1 - c) for finite points. Three mutually orthogonal directions
also give c: the orthocentre of the triangle of their vanishing points.
"""

import numpy as np


class DegenerateGeometry(ValueError):
    """The vanishing points do not determine what was asked (the message says why)."""


def focal_from_orthogonal_vps(v0, v1, principal_point, min_w=1e-6):
    """Focal length (px) from two orthogonal vanishing points (homogeneous (3,)).

    Raises:
        DegenerateGeometry: a point at infinity (its direction parallel to the image plane
        leaves f undetermined) or f^2 <= 0 (the points cannot be orthogonal directions).
    """
    v0, v1 = (np.asarray(v, dtype=np.float64) for v in (v0, v1))
    v0, v1 = v0 / np.linalg.norm(v0), v1 / np.linalg.norm(v1)
    cx, cy = principal_point
    # Compare w with the pixel scale of the point (a point 1e6 image widths away is
    # effectively at infinity).
    scale = 1.0 / 5000.0
    if abs(v0[2]) < min_w * scale or abs(v1[2]) < min_w * scale or \
            abs(v0[2] * v1[2]) < (1e-4 * scale) ** 2:
        raise DegenerateGeometry('a vanishing point is at infinity (its direction is parallel '
                                 'to the image plane): the focal length is undetermined')
    num = (v0[0] - cx * v0[2]) * (v1[0] - cx * v1[2]) + (v0[1] - cy * v0[2]) * \
        (v1[1] - cy * v1[2])
    f2 = -num / (v0[2] * v1[2])
    if not np.isfinite(f2) or f2 <= 0:
        raise DegenerateGeometry(f'f^2 = {f2:.4g} <= 0: these vanishing points are not of '
                                 'orthogonal directions for any focal length')
    return float(np.sqrt(f2))


def intrinsics_from_focal(focal, principal_point):
    """K (3, 3) with zero skew and square pixels."""
    cx, cy = principal_point
    return np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]])


def intrinsics_from_three_vps(v0, v1, v2):
    """K from three mutually orthogonal vanishing points (all finite).

    Raises:
        DegenerateGeometry: a point at infinity, collinear points, or f^2 <= 0.
    """
    pts = []
    for v in (v0, v1, v2):
        v = np.asarray(v, dtype=np.float64)
        if abs(v[2]) < 1e-12 * np.linalg.norm(v):
            raise DegenerateGeometry('three-point calibration needs finite vanishing points')
        pts.append(v[:2] / v[2])
    a, b, c = pts
    # Orthocentre: intersection of the altitudes from a and from b.
    m = np.array([c - b, c - a])
    rhs = np.array([(c - b) @ a, (c - a) @ b])
    if abs(np.linalg.det(m)) < 1e-9 * max(np.linalg.norm(m) ** 2, 1.0):
        raise DegenerateGeometry('the three vanishing points are collinear')
    centre = np.linalg.solve(m, rhs)
    f2 = -(a - centre) @ (b - centre)
    if f2 <= 0:
        raise DegenerateGeometry(f'f^2 = {f2:.4g} <= 0: not three orthogonal directions')
    return intrinsics_from_focal(float(np.sqrt(f2)), centre)


def normal_from_vp(v0, K):
    """Unit direction K^-1 v0, oriented towards the camera (n_z <= 0)."""
    n = np.linalg.solve(K, np.asarray(v0, dtype=np.float64))
    n /= np.linalg.norm(n)
    return -n if n[2] > 0 else n


def focal_from_fov(fov_deg, width):
    """Focal length (px) of a horizontal field of view (degrees) over ``width`` pixels."""
    if not 1.0 <= fov_deg <= 179.0:
        raise ValueError(f'a horizontal field of view is 1-179 degrees, got {fov_deg}')
    return 0.5 * width / np.tan(np.radians(fov_deg) / 2)


def fov_from_focal(focal, width):
    """Horizontal field of view (degrees) of a focal length (px) over ``width`` pixels."""
    return float(np.degrees(2 * np.arctan(0.5 * width / focal)))

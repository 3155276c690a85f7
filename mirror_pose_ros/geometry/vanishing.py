"""Vanishing points from segments: RANSAC over pairs, then a confidence-weighted geometric
refinement, in homogeneous coordinates (a vanishing point at infinity is fine).

The error of a segment (endpoints a, b) against a vanishing point v is the distance of the
endpoints to the line through v and the segment's midpoint; for v at infinity that line is
parallel to v's direction.
"""

from dataclasses import dataclass

import numpy as np


@dataclass
class VanishingPoint:
    """v: (3,) homogeneous unit vector; inliers: (N,) bool; rms_px: refined error;
    sigma_deg: spread of the direction towards v (uncertainty) seen from the image centre."""

    v: np.ndarray
    inliers: np.ndarray
    rms_px: float
    sigma_deg: float

    @property
    def count(self):
        """Number of inlier segments."""
        return int(self.inliers.sum())


def _h(p):
    return np.concatenate([p, np.ones(p.shape[:-1] + (1,))], axis=-1)


def cross_rows(a, b):
    """Cross products along the last axis, (..., 3) x (..., 3) -> (..., 3), broadcast
    (np.cross spends ~50 us a call on its axis handling; pairing calls it hundreds of
    times a frame)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def segment_errors(a, b, v):
    """Endpoint distance (px) of each segment to the line through v and its midpoint.

    a, b: (N, 2) endpoints; v: (3,) homogeneous. -> (N,)
    """
    mid = 0.5 * (a + b)
    line = cross_rows(_h(mid), v)  # (N, 3)
    norm = np.linalg.norm(line[:, :2], axis=1)
    dist = np.abs((_h(a) * line).sum(1)) / np.maximum(norm, 1e-12)
    return np.where(norm > 1e-12, dist, np.inf)


def _segment_errors_many(a, b, vs):
    """:func:`segment_errors` for several vanishing points at once. vs: (H, 3) -> (H, N).

    The endpoint-line distance is linear in v over a v-linear norm: |C v| / |(M1 v, M2 v)|
    with per-segment rows C, M1, M2, so all hypotheses cost one matrix product each.
    """
    return _errors_at(_segment_rows(a, b), vs)


def _weighted_vp(a, b, w):
    """Least-squares point nearest (algebraically) to all segment lines; homogeneous."""
    return vanishing_point(correspondence_lines(a, b), w)


def homogeneous(xy):
    """(N, 2) -> (N, 3) with w = 1."""
    return np.concatenate([xy, np.ones((len(xy), 1))], axis=1)


def correspondence_lines(real_xy, mirror_xy):
    """Image lines through each real keypoint and its reflection. (N, 2) x2 -> (N, 3) unit."""
    lines = cross_rows(homogeneous(real_xy), homogeneous(mirror_xy))
    return lines / np.linalg.norm(lines[:, :2], axis=1, keepdims=True).clip(1e-12)


def vanishing_point(lines, weights=None):
    """Least-squares common point of lines, homogeneous (may be at infinity).

    Args:
        lines: (N, 3) with unit normals (a^2 + b^2 = 1), so l . v is a point-line distance
        for v = (x, y, 1); weights: (N,) or None.
    Returns:
        (3,) unit vector v with sum_i w_i (l_i . v)^2 minimal.
    """
    w = np.ones(len(lines)) if weights is None else np.asarray(weights, dtype=np.float64)
    # Precondition: points are ~1000 px, so scale the third coordinate for conditioning.
    s = 1000.0
    a = lines * np.array([1.0, 1.0, 1.0 / s])[None] * np.sqrt(w)[:, None]
    v = np.linalg.svd(a, full_matrices=False)[2][-1]  # (no N x N U)
    v = v * np.array([1.0, 1.0, 1.0 / s])
    return v / np.linalg.norm(v)


def epipolar_distance(real_xy, mirror_xy, v0):
    """Distance (px) of each reflected point from the line through its real point and v0.

    Every true correspondence lies on a line through the vanishing point of the mirror
    normal (the mirror's epipolar geometry); a mislabelled pair (a detector's left/right
    swap, an outlier) usually does not. real_xy, mirror_xy: (N, 2); v0: (3,) -> (N,).
    """
    lines = cross_rows(homogeneous(real_xy), v0)
    norm = np.linalg.norm(lines[:, :2], axis=1)
    return np.abs((homogeneous(mirror_xy) * lines).sum(1)) / np.maximum(norm, 1e-12)


def _segment_rows(a, b):
    """The rows (c, m1, m2), each (N, 3), of :func:`_segment_errors_many`'s formula."""
    mid = 0.5 * (a + b)
    c = np.stack([a[:, 1] - mid[:, 1], mid[:, 0] - a[:, 0],
                  a[:, 0] * mid[:, 1] - a[:, 1] * mid[:, 0]], axis=1)
    zeros, ones = np.zeros(len(a)), np.ones(len(a))
    return c, np.stack([zeros, -ones, mid[:, 1]], axis=1), \
        np.stack([ones, zeros, -mid[:, 0]], axis=1)


def _errors_at(rows, vs):
    """(H, N) endpoint distances of the segments whose :func:`_segment_rows` are ``rows``
    from the vanishing points vs (H, 3)."""
    c, m1, m2 = rows
    num, norm = np.abs(vs @ c.T), np.hypot(vs @ m1.T, vs @ m2.T)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(norm > 1e-12, num / np.maximum(norm, 1e-12), np.inf)


def refine(a, b, w, v, iters=10):
    """Gauss-Newton refinement of the geometric error over v on the unit sphere (the
    errors of v and of its two tangent steps in one matrix product a step)."""
    rows, sw = _segment_rows(a, b), np.sqrt(w)
    best = float((w * _errors_at(rows, v[None])[0] ** 2).sum())
    h = 1e-7
    for _ in range(iters):
        # Tangent-plane parametrisation; numeric Jacobian of the 2-d update.
        u1 = cross_rows(v, [1.0, 0, 0] if abs(v[0]) < 0.9 else [0, 1.0, 0])
        u1 /= np.linalg.norm(u1)
        u2 = cross_rows(v, u1)
        probe = np.stack([v, v + h * u1, v + h * u2])
        probe[1:] /= np.linalg.norm(probe[1:], axis=1, keepdims=True)
        r = sw[None] * _errors_at(rows, probe)                          # (3, N)
        r0, jac = r[0], ((r[1:] - r[0]) / h).T                          # (N,), (N, 2)
        step, *_ = np.linalg.lstsq(jac.T @ jac + 1e-9 * np.eye(2), -jac.T @ r0, rcond=None)
        cand = v + step[0] * u1 + step[1] * u2
        cand /= np.linalg.norm(cand)
        c = float((w * _errors_at(rows, cand[None])[0] ** 2).sum())
        if c < best - 1e-12 * max(best, 1.0):
            v, best = cand, c
        else:
            break
    return v


def estimate_vanishing_point(a, b, weights=None, threshold_px=6.0, iterations=500, seed=0,
                             min_segment_px=5.0, score_max=None):
    """Robust vanishing point of segments a_i -> b_i.

    Args:
        a, b: (N, 2) endpoints in pixels; weights: (N,) confidences or None.
        threshold_px: inlier threshold on the endpoint distance.
        score_max: score the RANSAC hypotheses on at most this many segments (a seeded
            random subset; the refinement uses every inlier), None: on all. The live
            estimate (:class:`IncrementalVanishingPoint`) uses 800: a stream of several
            people holds 3,000 segments, and scoring them all took half of a 32 ms
            re-estimate.
    Returns:
        :class:`VanishingPoint`.
    Raises:
        ValueError: fewer than 2 usable segments, or all of them parallel with nothing
        to refine (the message says which).
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64)
    usable = (np.linalg.norm(b - a, axis=1) >= min_segment_px) & (w > 0) & \
        np.all(np.isfinite(a), 1) & np.all(np.isfinite(b), 1)
    if usable.sum() < 2:
        raise ValueError(f'need at least 2 usable segments for a vanishing point, got '
                         f'{int(usable.sum())}')
    idx = np.nonzero(usable)[0]
    au, bu, wu = a[idx], b[idx], w[idx]
    lines = cross_rows(_h(au), _h(bu))
    rng = np.random.default_rng(seed)
    n = len(idx)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)] if n * (n - 1) / 2 <= \
        iterations else [tuple(rng.choice(n, 2, replace=False)) for _ in range(iterations)]
    if not pairs:
        raise ValueError('all segments lie on one line: no vanishing point')
    pi, pj = np.array(pairs).T
    hyp = cross_rows(lines[pi], lines[pj])                                # (H, 3)
    nv = np.linalg.norm(hyp, axis=1)
    ok = nv >= 1e-12
    if not ok.any():
        raise ValueError('all segments lie on one line: no vanishing point')
    hyp = hyp[ok] / nv[ok, None]
    sa, sb, sw = au, bu, wu  # the segments the hypotheses are scored on
    if score_max is not None and n > score_max:
        sub = np.sort(rng.choice(n, score_max, replace=False))
        sa, sb, sw = au[sub], bu[sub], wu[sub]
    scores = np.concatenate([(sw[None] * (_segment_errors_many(sa, sb, part) < threshold_px))
                             .sum(1) for part in np.array_split(hyp, -(-len(hyp) // 64))])
    best_v = hyp[int(np.argmax(scores))]  # the first best, as the scan in order would
    inl = segment_errors(au, bu, best_v) < threshold_px
    if inl.sum() < 2:
        # (the two segments that made best_v are not within threshold_px of it: nearly
        # parallel segments whose meeting point is far off and ill-conditioned)
        raise ValueError(f'no two of the {n} segments agree on a vanishing point within '
                         f'{threshold_px:g} px')
    v = refine(au[inl], bu[inl], wu[inl], _weighted_vp(au[inl], bu[inl], wu[inl]))
    for _ in range(2):  # re-select inliers around the refined point
        again = segment_errors(au, bu, v) < threshold_px
        if again.sum() < 2:  # the refined point lost its support: keep the last set
            break
        inl = again
        v = refine(au[inl], bu[inl], wu[inl], _weighted_vp(au[inl], bu[inl], wu[inl]))
    err = segment_errors(au, bu, v)
    inliers = np.zeros(len(a), dtype=bool)
    inliers[idx[inl]] = True
    rms = float(np.sqrt(np.average(err[inl] ** 2, weights=wu[inl]))) if inl.any() else np.inf
    # Uncertainty: spread of the inlier segments' directions about the direction to v.
    mid = 0.5 * (au[inl] + bu[inl])
    dirs = bu[inl] - au[inl]
    to_v = v[:2][None] - mid * v[2]
    ang = np.degrees(np.arccos(np.clip(np.abs((dirs * to_v).sum(1)) / np.maximum(
        np.linalg.norm(dirs, axis=1) * np.linalg.norm(to_v, axis=1), 1e-12), 0, 1)))
    sigma = float(np.sqrt(np.average(ang ** 2, weights=wu[inl])) / np.sqrt(max(inl.sum(), 1)))
    if v[2] < 0:
        v = -v
    return VanishingPoint(v=v, inliers=inliers, rms_px=rms, sigma_deg=sigma)


def mirror_correspondences(real, mirror, flip, min_conf=0.0):
    """Segments joining each real keypoint to its reflection.

    real, mirror: (T, K, 3) keypoints (mirror in detector labels); flip: the format's
    left/right permutation. Returns a (N, 2), b (N, 2), weights (N,).
    """
    real = np.asarray(real, dtype=np.float64).reshape(-1, len(flip), 3)
    mirror = np.asarray(mirror, dtype=np.float64).reshape(-1, len(flip), 3)[:, flip]
    ok = (real[..., 2] > min_conf) & (mirror[..., 2] > min_conf)
    return real[ok][:, :2], mirror[ok][:, :2], np.minimum(real[ok][:, 2], mirror[ok][:, 2])


class IncrementalVanishingPoint:
    """v0 updated frame by frame for a live stream (static camera and mirror).

    Keeps the most recent ``capacity`` segments; re-runs the robust estimate every
    ``every`` frames (or on demand) and reports whether it moved by more than
    ``change_deg`` (direction seen from the image centre), so a node republishes only
    on material changes. Each re-estimate that does not move it doubles the interval, up
    to ``max_every`` frames; one that does goes back to ``every``. (A re-estimate takes
    ~20 ms: every 10 frames of a 60 fps stream it took a quarter of a core beside the
    fitting, on 2 cores.)
    """

    def __init__(self, capacity=3000, every=10, change_deg=0.2, threshold_px=6.0,
                 centre=(960.0, 540.0), focal_guess=1500.0, score_max=800, max_every=160):
        self.capacity, self.every, self.change_deg = capacity, every, change_deg
        self.max_every = max(every, max_every)
        self.interval, self.next_at = every, every  # (the current interval, its next frame)
        self.score_max = score_max  # (estimate_vanishing_point's: a stream's re-estimates)
        self.threshold_px = threshold_px
        self.ray = np.diag([1.0 / focal_guess, 1.0 / focal_guess, 1.0])
        self.ray[:2, 2] = -np.asarray(centre) / focal_guess
        self.a = np.zeros((0, 2))
        self.b = np.zeros((0, 2))
        self.w = np.zeros(0)
        self.frames = 0
        self.estimate = None

    def add(self, a, b, w):
        """Add one frame's segments; returns True when the estimate changed materially."""
        self.a = np.vstack([self.a, a])[-self.capacity:]
        self.b = np.vstack([self.b, b])[-self.capacity:]
        self.w = np.concatenate([self.w, w])[-self.capacity:]
        self.frames += 1
        if self.frames < self.next_at and self.estimate is not None:
            return False
        changed = self.update()
        self.interval = self.every if changed or self.estimate is None else \
            min(2 * self.interval, self.max_every)
        self.next_at = self.frames + self.interval
        return changed

    def update(self):
        """Re-estimate from everything added so far; returns whether the estimate changed."""
        if len(self.a) < 2:
            return False
        try:
            new = estimate_vanishing_point(self.a, self.b, self.w,
                                           threshold_px=self.threshold_px,
                                           iterations=200, seed=self.frames,
                                           score_max=self.score_max)
        except ValueError:
            return False
        old, self.estimate = self.estimate, new
        if old is None:
            return True
        d0, d1 = self.ray @ old.v, self.ray @ new.v
        cos = abs(d0 @ d1) / (np.linalg.norm(d0) * np.linalg.norm(d1))
        return bool(np.degrees(np.arccos(min(cos, 1.0))) > self.change_deg)

"""Who is the reflection: pairing detected people and labelling their roles.

Cues (no IDs needed):
* a person and their reflection correspond joint i <-> FLIP[i] (a detector labels the
  reflection by how it looks), and all correspondence lines meet at v0, the vanishing
  point of the mirror normal; an unrelated pair, or the unflipped labelling, does not;
* the reflection is always farther from the camera than the person (|P'|^2 = |P|^2 -
  4 d (n . P - d) > |P|^2 when camera and person are in front of the mirror, d < 0), so
  it appears smaller, and along each correspondence line it lies between the real point
  and v0.
Medians keep a pair recognisable through a detector's left/right swap of one limb.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.geometry.vanishing import correspondence_lines, cross_rows, \
    epipolar_distance, vanishing_point

FLIP25 = np.array(kpfmt.FLIP['body25'])
IDENTITY = np.arange(25)
# Keypoints no detector limb swap moves: the hips and the face's sides.
CORE = np.isin(np.arange(25), [kpfmt.BODY25.index(n) for n in (
    'mid_hip', 'left_hip', 'right_hip', 'left_eye', 'right_eye', 'left_ear', 'right_ear',
    'nose', 'neck')])
SEGMENTS = [(kpfmt.BODY25.index(a), kpfmt.BODY25.index(b)) for a, b in kpfmt.BODY25_EDGES]


@dataclass
class RoleAssignment:
    """Indices into the people list; ``mirror_relabelled``: the reflection's labels had to
    be left/right swapped as a whole to correspond (its detector labelled it like a real
    person seen from the other side)."""

    real: int
    mirror: int
    score: float
    mirror_relabelled: bool = False
    cue: str = ''


def _size(kp, other):
    """Summed length of the skeleton segments visible in both people (px)."""
    total = 0.0
    for a, b in SEGMENTS:
        if min(kp[a, 2], kp[b, 2], other[a, 2], other[b, 2]) > 0:
            total += np.linalg.norm(kp[a, :2] - kp[b, :2])
    return total


def person_height(kp):
    """The vertical extent (px) of a detection's visible keypoints (25, 3), at least 1:
    the scale pair scores are per 1000 px of."""
    vis = kp[kp[:, 2] > 0]
    return max(float(np.ptp(vis[:, 1])) if len(vis) > 1 else 0.0, 1.0)


def robust_pair_v0(a, b, w, iterations=3):
    """One pair's own v0 from its correspondences a, b (N, 2) px, weights w (N,): the
    least-squares point of their correspondence lines, reweighted ``iterations`` times
    (Cauchy weights on each line's distance from it, scale 1.5 x the median and at least
    2 px). The least-squares point alone is pulled off by one outlier or limb swap: a true
    pair then scored 22-68 px per 1000 against 4-12 at the true v0 and lost to a wrong one
    (crowd seed 26, 2 people, frames 0-3: a person paired with the other person). Starting
    from it, not from the best of the lines' intersections, keeps it near the points' common
    structure. Returns (3,) unit."""
    lines = correspondence_lines(a, b)
    w = np.asarray(w, dtype=np.float64)
    v = vanishing_point(lines, w)
    for _ in range(iterations):
        d = epipolar_distance(a, b, v)
        scale = max(1.5 * float(np.median(d)), 2.0)
        v = vanishing_point(lines, w / (1.0 + (d / scale) ** 2))
    return v


def pair_score(a, b, labelling, v0=None, min_points=4, mask=None, robust=False):
    """Median epipolar distance (per 1000 px of height) of b's points against a's.

    a, b: (25, 3); labelling: index array mapping a's joint i to b's joint. Without ``v0``
    the pair's own: the least-squares point of its correspondence lines, or with
    ``robust`` :func:`robust_pair_v0`. Returns (score, v0 used) or (inf, None) with fewer
    than ``min_points`` correspondences.
    """
    bb = b[labelling]
    ok = (a[:, 2] > 0) & (bb[:, 2] > 0)
    if mask is not None:
        ok &= mask
        min_points = min(min_points, 3)
    if ok.sum() < min_points:
        return np.inf, None
    if v0 is None and robust:
        v0 = robust_pair_v0(a[ok, :2], bb[ok, :2], np.minimum(a[ok, 2], bb[ok, 2]))
    elif v0 is None:
        lines = correspondence_lines(a[ok, :2], bb[ok, :2])
        v0 = vanishing_point(lines, np.minimum(a[ok, 2], bb[ok, 2]))
    dist = epipolar_distance(a[ok, :2], bb[ok, :2], v0)
    scale = 1000.0 / max(person_height(a), person_height(b))
    return float(np.median(dist) * scale), v0


def pair_scores_at(people, labelling, v0, min_points=4):
    """:func:`pair_score` of every two people at one v0, in one go: (n, n), entry (i, j)
    for i < j the score of people[i] against people[j] (inf below the diagonal and where
    fewer than ``min_points`` correspondences are seen). people: list of (25, 3)."""
    n = len(people)
    out = np.full((n, n), np.inf)
    if n < 2:
        return out
    kp = np.stack([np.asarray(p, dtype=np.float64) for p in people])       # (n, 25, 3)
    flipped = kp[:, labelling]
    real = np.concatenate([kp[..., :2], np.ones(kp.shape[:2] + (1,))], -1)
    lines = cross_rows(real, v0)                                            # (n, 25, 3)
    norm = np.maximum(np.linalg.norm(lines[..., :2], axis=-1), 1e-12)       # (n, 25)
    other = np.concatenate([flipped[..., :2], np.ones(kp.shape[:2] + (1,))], -1)
    dist = np.abs(np.einsum('ikc,jkc->ijk', lines, other)) / norm[:, None]  # (n, n, 25)
    ok = (kp[:, None, :, 2] > 0) & (flipped[None, :, :, 2] > 0)
    iu, ju = np.triu_indices(n, 1)
    d, m = dist[iu, ju], ok[iu, ju]                                         # (pairs, 25)
    count = m.sum(1)
    srt = np.sort(np.where(m, d, np.inf), axis=1)  # (the seen ones first)
    rows = np.arange(len(iu))
    lo, hi = np.maximum(count - 1, 0) // 2, count // 2
    med = 0.5 * (srt[rows, lo] + srt[rows, np.minimum(hi, srt.shape[1] - 1)])
    height = np.array([person_height(p) for p in kp])
    scale = 1000.0 / np.maximum(height[iu], height[ju])
    vals = np.where(count >= min_points, med * scale, np.inf)
    out[iu, ju] = vals
    return out


def which_is_reflection(a, b, labelling, v0=None, far=20000.0):
    """True when b (not a) is the reflection. a, b: (25, 3); labelling as in pair_score.

    v0: the mirror normal's vanishing point (known, or estimated from this pair's lines);
    the order along the correspondence lines decides while v0 is within ``far`` px,
    the apparent sizes otherwise.
    """
    bb = b[labelling]
    if v0 is not None and abs(v0[2]) > 1e-12 and np.linalg.norm(v0[:2] / v0[2]) < far:
        ok = (a[:, 2] > 0) & (bb[:, 2] > 0)
        if ok.sum() >= 3:
            p = v0[:2] / v0[2]
            da = np.linalg.norm(a[ok, :2] - p, axis=1)
            db = np.linalg.norm(bb[ok, :2] - p, axis=1)
            # The reflection lies between the real point and v0: nearer v0.
            return bool(np.median(db - da) < 0)
    return _size(bb, a) < _size(a, bb)


def assign_roles(people, v0=None, max_score=25.0):
    """Pair people with their reflections.

    Args:
        people: list of (25, 3) BODY_25 keypoints (x, y, confidence) of one image.
        v0: (3,) vanishing point of the mirror normal if known (calibration), or None.
        max_score: largest accepted median epipolar distance, px per 1000 px of height
            (about 5x the distance detector noise gives).
    Returns:
        list of :class:`RoleAssignment`, best pairs first; people left over are unpaired.
    """
    people = [np.asarray(p, dtype=np.float64) for p in people]
    candidates = []
    if v0 is not None:  # every pair's scores at the one v0 in one go (the same numbers)
        flips = pair_scores_at(people, FLIP25, v0)
        sames = pair_scores_at(people, IDENTITY, v0)
    for i in range(len(people)):
        for j in range(i + 1, len(people)):
            if v0 is None:
                flip, vf = pair_score(people[i], people[j], FLIP25, v0)
                same, vs = pair_score(people[i], people[j], IDENTITY, v0)
            else:
                flip, same, vf, vs = float(flips[i, j]), float(sames[i, j]), v0, v0
            # Detectors label a reflection by its looks, so the flipped labelling is the
            # rule; a near-symmetric pose can fit both, so the whole-body relabelling is
            # taken only when the flipped one is not acceptable at all.
            score, lab, relabelled, vv = flip, FLIP25, False, vf
            if flip > max_score and same < 0.5 * flip:
                # Whole-body relabelling, or limb swaps in one view? Decide on the keypoints
                # no limb swap moves (hips, eyes, ears).
                # Each against its own labelling's v0 (a v0 fitted to the few core points
                # alone would fit either labelling).
                core_flip, _ = pair_score(people[i], people[j], FLIP25,
                                          vf if v0 is None else v0, mask=CORE)
                core_same, _ = pair_score(people[i], people[j], IDENTITY,
                                          vs if v0 is None else v0, mask=CORE)
                if core_same < core_flip:
                    score, lab, relabelled, vv = same, IDENTITY, True, vs
                elif core_flip <= max_score:
                    score = core_flip
            if score <= max_score:
                candidates.append((score, i, j, lab, relabelled, vv))
    candidates.sort(key=lambda c: c[0])
    used, out = set(), []
    for score, i, j, lab, relabelled, vv in candidates:
        if i in used or j in used:
            continue
        b_is_mirror = which_is_reflection(people[i], people[j], lab, vv)
        real, mirror = (i, j) if b_is_mirror else (j, i)
        cue = 'v0-order' if v0 is not None else 'pair-v0-order'
        out.append(RoleAssignment(real=real, mirror=mirror, score=score,
                                  mirror_relabelled=relabelled, cue=cue))
        used |= {i, j}
    return out


def mirror_in_detector_labels(assignment: RoleAssignment, people) -> Optional[np.ndarray]:
    """The reflection's keypoints labelled as a detector labels a reflection (what the
    fitter expects): unchanged, or left/right swapped when the pair was relabelled."""
    kp = np.asarray(people[assignment.mirror], dtype=np.float64)
    return kp[FLIP25] if assignment.mirror_relabelled else kp


def assign_roles_sequence(frames_people, max_score=25.0):
    """Roles for every frame of a static camera and mirror: a first pass pairs people
    frame by frame with a free v0, the pairs' correspondences give one robust v0 (RANSAC),
    and a second pass assigns all frames against it.

    Args:
        frames_people: list (frames) of lists of (25, 3) keypoints.
    Returns:
        (list of assignment lists per frame, v0 (3,) or None).
    """
    from mirror_pose_ros.geometry.vanishing import estimate_vanishing_point

    first = [assign_roles(people, None, max_score) for people in frames_people]
    a_pts, b_pts, weights = [], [], []
    for people, roles in zip(frames_people, first):
        for r in roles:
            real = np.asarray(people[r.real], dtype=np.float64)
            mirror = mirror_in_detector_labels(r, people)[FLIP25]
            ok = (real[:, 2] > 0) & (mirror[:, 2] > 0)
            a_pts.append(real[ok, :2])
            b_pts.append(mirror[ok, :2])
            weights.append(np.minimum(real[ok, 2], mirror[ok, 2]))
    if not a_pts or sum(len(a) for a in a_pts) < 8:
        return first, None
    try:
        vp = estimate_vanishing_point(np.concatenate(a_pts), np.concatenate(b_pts),
                                      np.concatenate(weights))
    except ValueError:
        return first, None
    return [assign_roles(people, vp.v, max_score) for people in frames_people], vp.v

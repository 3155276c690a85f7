"""Mirror calibration from keypoints (and optional scene lines): v0, v1, focal, K, normal.

Pipeline (static camera and mirror, many frames):
1. who is the reflection in each frame (IDs when given, else :mod:`roles`);
2. v0, the vanishing point of the mirror normal, from all person <-> reflection
   correspondence lines (RANSAC + geometric refinement, :mod:`vanishing`);
3. v1 from segments parallel to the mirror (edges file or EasyMocap ``vanish_line``);
   a vertical direction (also parallel to a vertical mirror) when given as a third set;
4. the focal length: given; or from v0 and v1 (principal point at the image centre);
   or K from three orthogonal points; with no lines at all, see
   :func:`mirror_pose_ros.fitting.focal.focal_by_fit` (annotation-free, by fitting);
5. the normal n = K^-1 v0.
"""

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import yaml

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.geometry import intrinsics as intr
from mirror_pose_ros.geometry.roles import assign_roles_sequence
from mirror_pose_ros.geometry.vanishing import estimate_vanishing_point

FLIP25 = np.array(kpfmt.FLIP['body25'])


@dataclass
class Calibration:
    """Result of :func:`calibrate`. Vanishing points homogeneous (3,), pixels."""

    v0: Optional[np.ndarray] = None
    v1: Optional[np.ndarray] = None
    v_vertical: Optional[np.ndarray] = None
    focal_px: Optional[float] = None
    K: Optional[np.ndarray] = None
    normal: Optional[np.ndarray] = None
    inliers: int = 0
    correspondences: int = 0
    v0_sigma_deg: Optional[float] = None
    method: str = ''
    focal_source: str = ''
    roles: dict = field(default_factory=dict)
    errors: list = field(default_factory=list)
    focal_info: Optional[dict] = None   # the auto estimate's grid, interval, at_edge
    scene_lines: Optional[dict] = None  # what the image's lines gave (geometry/lines.py)

    def to_json(self):
        """The calibration as JSON-ready values (calibrate --json)."""
        def arr(x):
            return None if x is None else np.asarray(x, dtype=np.float64).tolist()
        return {'v0': arr(self.v0), 'v1': arr(self.v1), 'v_vertical': arr(self.v_vertical),
                'focal_px': self.focal_px, 'K': arr(self.K), 'normal': arr(self.normal),
                'inliers': int(self.inliers), 'correspondences': int(self.correspondences),
                'v0_sigma_deg': self.v0_sigma_deg, 'method': self.method,
                'focal_source': self.focal_source, 'focal_info': self.focal_info,
                'roles': self.roles, 'errors': list(self.errors)}


def read_edges_file(path):
    """Segments from a YAML/JSON file: {'parallel': [[[x, y], [x, y]], ...],
    'perpendicular': [...], 'vertical': [...]} (EasyMocap's [x, y, c] points accepted).
    Returns a dict of (N, 2, 2) arrays."""
    with open(path) as fh:
        data = yaml.safe_load(fh)  # JSON is YAML
    if isinstance(data, list):  # EasyMocap vanish_line layout: three lists
        data = dict(zip(('parallel', 'perpendicular', 'vertical'), data))
    if not isinstance(data, dict):
        raise ValueError(f'{path}: expected parallel/perpendicular/vertical segment lists')
    out = {}
    for key in ('parallel', 'perpendicular', 'vertical'):
        segs = data.get(key) or []
        try:
            arr = np.asarray(segs, dtype=np.float64)
        except ValueError as exc:
            raise ValueError(f'{path}: {key} segments are not [[x, y], [x, y]] pairs') from exc
        if arr.size == 0:
            out[key] = np.zeros((0, 2, 2))
            continue
        if arr.ndim != 3 or arr.shape[1] != 2 or arr.shape[2] not in (2, 3):
            raise ValueError(f'{path}: {key} must be a list of [[x, y], [x, y]] segments, '
                             f'got shape {arr.shape}')
        out[key] = arr[..., :2]
    return out


def edges_from_vanish_lines(frames):
    """Segments from EasyMocap ``vanish_line`` entries of the frames (merged)."""
    out = {'parallel': [], 'perpendicular': [], 'vertical': []}
    for fr in frames:
        if fr.vanish_lines is None:
            continue
        for key, group in zip(('parallel', 'perpendicular', 'vertical'), fr.vanish_lines):
            if len(group):
                out[key].append(np.asarray(group)[..., :2])
    return {k: np.concatenate(v) if v else np.zeros((0, 2, 2)) for k, v in out.items()}


def pairs_from_frames(frames):
    """(name, real (25, 3), mirror (25, 3) in detector labels) per frame with a pair.

    Uses person IDs 0 (real) and 1 (reflection) when the annotations have them, else the
    role assignment over the whole sequence. Returns (pairs, roles dict, errors)."""
    pairs, roles, errors = [], {}, []
    need_roles = []
    for fr in frames:
        ids = [p.person_id for p in fr.people]
        if 0 in ids and 1 in ids:
            i, j = ids.index(0), ids.index(1)
            pairs.append((fr.name, fr.people[i].keypoints, fr.people[j].keypoints))
            roles[fr.name] = {'real': i, 'mirror': j, 'source': 'ids'}
        elif any(2 <= i < 100 for i in ids if i is not None):
            # several people, paired already (slots 2k / 2k + 1): the first pair is not in
            # this frame; the others are fitted on their own (slot_pairs)
            errors.append({'frame': fr.name, 'reason': 'pair 0/1 not in this frame (other '
                           'pairs are)'})
        else:
            need_roles.append(fr)
    if need_roles:
        # Tracks and votes over the clip (detect/pairing.py): one frame's geometry fails
        # in fast motion and flips, the pair's history does not.
        from mirror_pose_ros.detect.pairing import pair_clip
        people_lists = [[p.keypoints for p in fr.people] for fr in need_roles]
        _, v0 = assign_roles_sequence(people_lists)
        for fr, r in zip(need_roles, pair_clip(people_lists, v0=v0)):
            if r is None:
                errors.append({'frame': fr.name, 'reason': 'no person/reflection pair found'})
                continue
            pairs.append((fr.name, fr.people[r.real].keypoints, r.mirror_kp))
            roles[fr.name] = {'real': r.real, 'mirror': r.mirror, 'source': r.cue}
    order = {fr.name: k for k, fr in enumerate(frames)}
    pairs.sort(key=lambda p: order[p[0]])
    return pairs, roles, errors


def slot_pairs(frames):
    """The further pairs of a several-people folder ({slot k >= 1: [(frame, real (25, 3),
    mirror (25, 3))]}: personIDs 2k and 2k + 1, detect/run.py's PairSlots)."""
    slots = {}
    for fr in frames:
        by_id = {p.person_id: p.keypoints for p in fr.people if p.person_id is not None}
        for pid in by_id:
            if 2 <= pid < 100 and pid % 2 == 0 and pid + 1 in by_id:
                slots.setdefault(pid // 2, []).append((fr.name, by_id[pid], by_id[pid + 1]))
    return slots


def _segments(arr):
    return arr[:, 0, :], arr[:, 1, :]


def calibrate(frames, image_size, edges=None, focal=None, K=None, threshold_px=None,
              free_principal_point=False, auto_focal=None):
    """Calibrate from annotation frames (:class:`~mirror_pose_ros.io.annotations.Frame`).

    Args:
        image_size: (width, height) for the principal point (image centre).
        edges: dict of segment arrays (:func:`read_edges_file`) or None (then the frames'
            ``vanish_line`` entries, if any).
        focal / K: known intrinsics (skip the focal estimation).
        free_principal_point: with v0, v1 and a vertical point, estimate the principal
            point too (the orthocentre; sensitive to noise), instead of the image centre.
        auto_focal: callable (pairs, v0) -> focal px (or (focal, info) as focal_by_fit
            returns it), used when nothing else gives one.
        threshold_px: RANSAC inlier threshold for v0; default 1% of the median height of
            the people (keypoint noise grows with apparent size).
    Returns:
        :class:`Calibration` (fields None where they cannot be determined; ``errors`` says
        why).
    """
    cal = Calibration()
    pairs, cal.roles, cal.errors = pairs_from_frames(frames)
    # v0 from every pair together: the first (ids 0/1) and a several-people folder's others
    # (more people, more correspondences: a better mirror, docs/benchmarks.md)
    every = pairs + [p for slot in slot_pairs(frames).values() for p in slot]
    real = np.array([p[1] for p in every]).reshape(-1, 25, 3)
    mirror = np.array([p[2] for p in every]).reshape(-1, 25, 3)[:, FLIP25]
    ok = (real[..., 2] > 0) & (mirror[..., 2] > 0)
    a, b, w = real[ok][:, :2], mirror[ok][:, :2], np.minimum(real[ok][:, 2], mirror[ok][:, 2])
    edges = edges if edges is not None else edges_from_vanish_lines(frames)
    if len(edges.get('perpendicular', [])):  # lines along the normal also meet at v0
        pa, pb = _segments(edges['perpendicular'])
        a, b = np.vstack([a, pa]), np.vstack([b, pb])
        w = np.concatenate([w, np.ones(len(pa))])
    cal.correspondences = len(a)
    if threshold_px is None:
        heights = [np.ptp(kp[kp[:, 2] > 0, 1]) for p in pairs for kp in p[1:]
                   if (kp[:, 2] > 0).sum() > 1]
        threshold_px = max(0.01 * float(np.median(heights)), 2.0) if heights else 6.0
    try:
        vp0 = estimate_vanishing_point(a, b, w, threshold_px=threshold_px)
    except ValueError as exc:
        cal.errors.append({'stage': 'v0', 'reason': str(exc)})
        cal.method = 'failed'
        return cal
    cal.v0, cal.inliers, cal.v0_sigma_deg = vp0.v, vp0.count, vp0.sigma_deg
    if cal.inliers < 2 or not np.isfinite(vp0.rms_px):
        cal.errors.append({'stage': 'v0', 'reason': 'fewer than 2 consistent correspondences'})
    centre = (image_size[0] / 2.0, image_size[1] / 2.0)
    for key, attr in (('parallel', 'v1'), ('vertical', 'v_vertical')):
        segs = edges.get(key, np.zeros((0, 2, 2)))
        if len(segs) >= 2:
            try:
                setattr(cal, attr, estimate_vanishing_point(*_segments(segs), threshold_px=3.0).v)
            except ValueError as exc:
                cal.errors.append({'stage': attr, 'reason': str(exc)})
    if K is not None:
        cal.K, cal.focal_source = np.asarray(K, dtype=np.float64), 'given'
    elif focal is not None:
        cal.K, cal.focal_source = intr.intrinsics_from_focal(float(focal), centre), 'given'
    else:
        cal.K, cal.focal_source = _estimate_K(cal, centre, free_principal_point)
        if cal.K is None and auto_focal is not None and cal.v0 is not None:
            f = auto_focal(pairs, cal.v0)
            if isinstance(f, tuple):  # (focal, info) of focal_by_fit
                f, cal.focal_info = f
            cal.K, cal.focal_source = intr.intrinsics_from_focal(f, centre), 'auto'
            cal.errors = [e for e in cal.errors if e.get('stage') != 'focal']
    if cal.K is not None:
        cal.focal_px = float(0.5 * (cal.K[0, 0] + cal.K[1, 1]))
        cal.normal = intr.normal_from_vp(cal.v0, cal.K)
    cal.method = f'v0 from {cal.inliers}/{cal.correspondences} correspondences (RANSAC + ' \
        f'refinement); focal: {cal.focal_source or "unknown"}'
    return cal


def _estimate_K(cal, centre, free_principal_point):
    if free_principal_point and cal.v1 is not None and cal.v_vertical is not None:
        try:
            return intr.intrinsics_from_three_vps(cal.v0, cal.v1, cal.v_vertical), 'edges-3vp'
        except intr.DegenerateGeometry as exc:
            cal.errors.append({'stage': 'K', 'reason': str(exc)})
    for v, source in ((cal.v1, 'edges'), (cal.v_vertical, 'edges-vertical')):
        if v is not None:
            try:
                return intr.intrinsics_from_focal(intr.focal_from_orthogonal_vps(
                    cal.v0, v, centre), centre), source
            except intr.DegenerateGeometry as exc:
                cal.errors.append({'stage': 'focal', 'reason': str(exc)})
    cal.errors.append({'stage': 'focal', 'reason': 'no mirror-edge lines and no known '
                       'focal: use the annotation-free estimate (fitting.focal.focal_by_fit, '
                       '`mirror-pose calibrate --auto-focal`)'})
    return None, ''

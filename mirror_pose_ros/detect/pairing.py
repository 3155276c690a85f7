"""Person and reflection over time, without IDs: tracks, then roles by accumulated votes.

One frame's mirror geometry (:func:`~mirror_pose_ros.geometry.roles.assign_roles`: the
correspondence lines meet at v0, the reflection lies between the person and v0 and looks
smaller) fails exactly where real footage is hard: fast motion, flips, a detector's limb
swaps. So roles belong to **tracks**, not frames:

* tracks: detections carry a track id (the BlazePose backend tracks each person's region);
  without one, :class:`Associator` links them to the previous frame's people by the
  keypoint distance to a constant-velocity prediction (normalised by body height);
* roles: each frame in which a pair of tracks passes the geometric test votes for which
  of the two is the person (decayed, so a wrong start is corrected); frames where it fails
  (no acceptable pair) keep the pair's roles and its left/right labelling of the last good
  frame. A pair is established by ``min_votes`` agreeing frames' worth of evidence and is
  kept while both tracks live.
* labels: a reflection is taken as its detector labelled it (a reflection's looks: the
  flipped labelling) unless the pair's frames show it the other way. Before v0 is known
  one frame cannot tell: a side-on body fits both labellings within the noise and the
  pair's own v0 (fitted to each labelling) favours the wrong one (crowd bench: every
  whole-body relabelling in seeds 0-3 before v0 was known was wrong, and a cold start on
  it held a wrong basin for 40 frames, 146 mm). So until v0 is known the relabelling
  takes ``relabel_votes`` frames' worth of agreeing evidence (decayed like the roles);
  once v0 is known, the frame's own geometry decides, as it did.
* v0: once enough pairs were seen, the vanishing point of their correspondences (RANSAC)
  is given to the geometric test, as :func:`assign_roles_sequence` does for a whole clip.

Shapes: keypoints (25, 3) BODY_25 pixels and confidence.
"""

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from mirror_pose_ros.geometry.roles import FLIP25, IDENTITY, assign_roles, pair_score, \
    pair_scores_at, person_height
from mirror_pose_ros.geometry.vanishing import epipolar_distance, refine


def _height(kp):
    vis = kp[kp[:, 2] > 0]
    return max(float(np.ptp(vis[:, 1])) if len(vis) > 1 else 0.0,
               float(np.ptp(vis[:, 0])) if len(vis) > 1 else 0.0, 1.0)


def keypoint_distance(a, b):
    """How far apart two detections are, in body heights: the smaller of the median joint
    distance and the distance of their boxes' centres plus their size change (a box
    does not move when a detector swaps left and right); with fewer than 3 joints in
    either, the distance of their visible joints' means per the larger height. inf when
    either has none."""
    ok = (a[:, 2] > 0) & (b[:, 2] > 0)
    va, vb = a[a[:, 2] > 0, :2], b[b[:, 2] > 0, :2]
    if not len(va) or not len(vb):
        return np.inf
    h = max(_height(a), _height(b))
    if ok.sum() < 3 or len(va) < 3 or len(vb) < 3:
        return float(np.linalg.norm(va.mean(0) - vb.mean(0)) / h)
    joints = float(np.median(np.linalg.norm(a[ok, :2] - b[ok, :2], axis=1))) / h
    centre = np.linalg.norm((va.min(0) + va.max(0) - vb.min(0) - vb.max(0)) / 2) / h
    return min(joints, float(centre + abs(np.log(_height(a) / _height(b)))))


def _heights(kp):
    """:func:`_height` of many: kp (N, K, 3) -> (N,)."""
    vis = kp[..., 2] > 0
    big, small = np.where(vis[..., None], kp[..., :2], -np.inf), \
        np.where(vis[..., None], kp[..., :2], np.inf)
    ext = np.where((vis.sum(1) > 1)[:, None], big.max(1) - small.min(1), 0.0)  # (N, 2)
    return np.maximum(ext.max(1), 1.0)


def keypoint_distances(a, b):
    """:func:`keypoint_distance` of every detection in ``a`` (N, K, 3) to every one in
    ``b`` (M, K, 3), in a few array operations: (N, M)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    va, vb = a[..., 2] > 0, b[..., 2] > 0                                    # (N, K) (M, K)
    na, nb = va.sum(1), vb.sum(1)
    ha, hb = _heights(a), _heights(b)
    h = np.maximum(ha[:, None], hb[None])                                   # (N, M)
    mean_a = (a[..., :2] * va[..., None]).sum(1) / np.maximum(na, 1)[:, None]
    mean_b = (b[..., :2] * vb[..., None]).sum(1) / np.maximum(nb, 1)[:, None]
    means = np.linalg.norm(mean_a[:, None] - mean_b[None], axis=-1) / h
    ok = va[:, None] & vb[None]                                             # (N, M, K)
    d = np.linalg.norm(a[:, None, :, :2] - b[None, :, :, :2], axis=-1)
    n_ok = ok.sum(-1)
    # the median of the joints seen in both (by one sort, the unseen last as inf: what
    # np.nanmedian gives, in a tenth of its time), 0 where none is
    srt = np.sort(np.where(ok, d, np.inf), axis=-1)
    lo, hi = np.maximum(n_ok - 1, 0) // 2, np.minimum(n_ok // 2, d.shape[-1] - 1)
    med = 0.5 * (np.take_along_axis(srt, lo[..., None], -1) +
                 np.take_along_axis(srt, hi[..., None], -1))[..., 0]
    joints = np.where(n_ok > 0, med, 0.0) / h

    def box_centre(kp, vis):
        lo = np.where(vis[..., None], kp[..., :2], np.inf).min(1)
        hi = np.where(vis[..., None], kp[..., :2], -np.inf).max(1)
        return (lo + hi) / 2
    with np.errstate(all='ignore'):  # (a detection with no joint: inf, masked below)
        centre = np.linalg.norm(box_centre(a, va)[:, None] - box_centre(b, vb)[None],
                                axis=-1) / h + np.abs(np.log(ha[:, None] / hb[None]))
    out = np.minimum(joints, centre)
    few = (n_ok < 3) | (na < 3)[:, None] | (nb < 3)[None]
    out = np.where(few, means, out)
    return np.where((na == 0)[:, None] | (nb == 0)[None], np.inf, out)


def frame_v0(people, candidates=6, max_score=25.0):
    """:func:`frame_v0_support`'s v0 alone: (3,) or None."""
    return frame_v0_support(people, candidates, max_score)[0]


def frame_v0_support(people, candidates=6, max_score=25.0, out_candidates=None):
    """v0 of one frame with several people, by consensus: each of the ``candidates`` pairs
    whose correspondence lines meet best proposes its own v0, and the proposal under which
    most pairs (a matching: no one in two) meet well wins (support: the sum of
    ``max_score`` - score over them), refined on their inlying correspondences. Returns (v0 (3,) or
    None with no candidate, the supporting pairs [(i, j)]); ``out_candidates`` (a list)
    gets the proposing pairs, (score, i, j, their own v0), best first.

    A person and their own reflection meet exactly at v0 (up to noise); a person and
    someone else's reflection only roughly somewhere (measured on a hand-built frame:
    2.7-3.8 px per 1000 px for the right pair, 8-37 for the wrong ones, which agreed on a
    false v0 among themselves and outvoted the right pair in a RANSAC over all lines).
    The single best-meeting pair alone is not enough: in a frame of the crowd bench
    (seed 3, frame 0) a person and someone else's reflection met at 5.2, their v0 14.6 deg
    off, where under it only they paired; under the v0 of a right pair (7.9) all three
    people paired with their own reflections."""
    n = len(people)
    free = []
    for i in range(n):
        for j in range(i + 1, n):
            # (each pair's own v0 robust: one outlier or limb swap no longer moves the
            # candidate off; crowd seeds 24-35, 2 people: 98.8 -> 99.8% paired)
            score, v = pair_score(people[i], people[j], FLIP25, None, robust=True)
            if np.isfinite(score) and v is not None:
                free.append((score, i, j, v))
    if not free:
        return None, []
    free.sort(key=lambda c: c[0])
    if out_candidates is not None:
        out_candidates.extend(free[:candidates])
    best, best_support, best_pairs = free[0][3], -1.0, []
    for _, _, _, v in free[:candidates]:
        at_v = pair_scores_at(people, FLIP25, v)
        scored = sorted((at_v[i, j], i, j) for i in range(n) for j in range(i + 1, n))
        used, pairs, support = set(), [], 0.0
        for score, i, j in scored:
            if score > max_score:
                break
            if i in used or j in used:
                continue
            used |= {i, j}
            pairs.append((i, j))
            support += max_score - score
        if support > best_support:
            best, best_support, best_pairs = v, support, pairs
    if len(best_pairs) > 1:  # refined on every supporting pair's inlying correspondences
        pts_a, pts_b, w = [], [], []
        for i, j in best_pairs:
            a, bb = people[i], people[j][FLIP25]
            ok = (a[:, 2] > 0) & (bb[:, 2] > 0)
            d = epipolar_distance(a[ok, :2], bb[ok, :2], best)
            inl = d <= max(3.0 * float(np.median(d)), 3.0)  # (swaps, outliers: out)
            pts_a.append(a[ok, :2][inl])
            pts_b.append(bb[ok, :2][inl])
            w.append(np.minimum(a[ok, 2], bb[ok, 2])[inl])
        best = refine(np.concatenate(pts_a), np.concatenate(pts_b), np.concatenate(w), best)
    return best, best_pairs


class Associator:
    """Track ids for detections that have none: greedy matching to the previous frame's
    people (constant-velocity prediction), ``max_distance`` body heights at most, growing
    by that much a frame a track is missing (it comes back near where it was lost).

    Partly hidden people (behind someone, crossing them): where the detection or the
    track's last one shows fewer than ``partial`` joints, the match is on the track's
    memory instead, each joint where it was last seen (moved on at its velocity) for up
    to ``joint_memory`` frames, and distances are in the height of the whole remembered
    body, not of the part in view. (Crowd seeds 4 and 5, 4 people with occlusion: a person
    seen by 4-9 joints took a new id, or two crossing people swapped theirs. With the
    memory for every detection, two fully seen people crossing swapped: seed 5, 3 people.)
    """

    def __init__(self, max_distance=0.5, max_missing=10, joint_memory=8, partial=15):
        self.max_distance, self.max_missing = max_distance, max_missing
        self.joint_memory, self.partial = joint_memory, partial
        self.tracks: Dict[int, dict] = {}
        self.next_id = 0

    def __call__(self, people: Sequence[np.ndarray], veto=None) -> List[int]:
        """A track id per person of this frame ((25, 3) each). ``veto(i, track id, ids)``:
        True when detection i may not take that track (``ids``: the matches made so far,
        nearest first)."""
        costs = []
        if len(people) and self.tracks:
            tids = list(self.tracks)
            tracks = [self.tracks[t] for t in tids]
            steps = np.array([t['missing'] + 1 for t in tracks], dtype=np.float64)
            preds = np.stack([t['kp'] for t in tracks]).copy()
            preds[..., :2] += np.stack([t['vel'] for t in tracks]) * steps[:, None, None]
            memory = np.stack([t['memory'] for t in tracks]).copy()
            memory[..., :2] += np.stack([t['mvel'] for t in tracks]) * steps[:, None, None]
            dets = np.stack(people)
            dist = keypoint_distances(dets, preds)
            few = ((dets[..., 2] > 0).sum(1)[:, None] < self.partial) | \
                ((preds[..., 2] > 0).sum(1)[None] < self.partial)
            if few.any():
                dist = np.where(few, keypoint_distances(dets, memory), dist)
            # Nearest first, each within max_distance x (1 + frames missing). (Sorted by
            # the distance over (1 + missing), a lost track drew a moving person away from
            # their own: crowd seed 17, 4 people, a person's ids alternated every frame.)
            costs = [(float(dist[i, k]), i, tid, float(steps[k] - 1))
                     for i in range(len(people)) for k, tid in enumerate(tids)]
        ids, used = [None] * len(people), set()
        vetoed = {}  # detection -> the nearest track vetoed for it
        for cost, i, tid, gone in sorted(costs):
            if cost > self.max_distance * (1 + gone) or ids[i] is not None or tid in used:
                continue
            if veto is not None and veto(i, tid, ids):
                vetoed.setdefault(i, tid)
                continue
            ids[i] = tid
            used.add(tid)
        for i, tid in vetoed.items():  # a veto picks another track, never a new id
            if ids[i] is None and tid not in used:
                ids[i] = tid
                used.add(tid)
        for i, kp in enumerate(people):
            kp = np.asarray(kp, dtype=np.float64)
            if ids[i] is None:
                ids[i] = self.next_id
                self.next_id += 1
                self.tracks[ids[i]] = {'kp': kp, 'vel': np.zeros((25, 2)), 'missing': 0,
                                       'memory': kp.copy(), 'mvel': np.zeros((25, 2)),
                                       'age': np.zeros(25)}
                continue
            self._update(self.tracks[ids[i]], kp)
        for tid in list(self.tracks):
            if tid not in ids:
                self.tracks[tid]['missing'] += 1
                if self.tracks[tid]['missing'] > self.max_missing:
                    del self.tracks[tid]
        return ids

    def _update(self, t, kp):
        """Track ``t`` seen as ``kp`` (25, 3): its last detection and velocity; in its
        memory, the joints in view replace the remembered ones and the others move on at
        their velocity until ``joint_memory`` frames old."""
        steps = t['missing'] + 1
        ok = (kp[:, 2] > 0) & (t['kp'][:, 2] > 0)
        vel = np.zeros((25, 2))
        vel[ok] = (kp[ok, :2] - t['kp'][ok, :2]) / steps
        seen = kp[:, 2] > 0
        fresh = seen & (t['memory'][:, 2] > 0) & (t['age'] == 0)
        mvel = t['mvel'].copy()
        mvel[fresh] = 0.5 * (kp[fresh, :2] - t['memory'][fresh, :2]) / steps + \
            0.5 * mvel[fresh]
        mvel[seen & ~fresh] = 0.0
        memory = t['memory'].copy()
        memory[~seen, :2] += t['mvel'][~seen] * steps
        memory[seen] = kp[seen]
        age = np.where(seen, 0.0, t['age'] + steps)
        memory[age > self.joint_memory] = 0.0
        t.update(kp=kp, vel=0.5 * vel + 0.5 * t['vel'], missing=0, memory=memory,
                 mvel=mvel, age=age)


@dataclass
class Pairing:
    """One frame's answer: indices into that frame's people, the reflection's keypoints as
    the fitter takes them (detector labels), and how it was decided."""

    real: int
    mirror: int
    real_track: int
    mirror_track: int
    mirror_kp: np.ndarray
    cue: str           # 'geometry' (this frame agreed), 'tracks' (kept from earlier frames),
    #                    'few joints' (2-3 shared joints on a known v0: _few_joint_pairs)
    votes: float       # the pair's accumulated evidence for this role order (> 0)


class RoleTracker:
    """Roles of person and reflection per frame, from tracks and votes (module docstring).

    ``__call__(people, track_ids=None)`` with people a list of (25, 3) -> :class:`Pairing`
    or None (fewer than two people, or no pair established yet).
    """

    def __init__(self, max_score=25.0, decay=0.97, min_votes=0.5, v0_after=15,
                 v0_every=30, v0_frames=40, relabel_votes=3.5,
                 contradicted=0.5, rejected=3.0, early_frames=10, early_agree=3,
                 few_score=10.0):
        self.max_score, self.decay, self.min_votes = max_score, decay, min_votes
        self.relabel_votes, self.contradicted = relabel_votes, contradicted
        self.rejected = rejected
        self.early_frames, self.early_agree = early_frames, early_agree
        self.few_score = few_score  # (_few_joint_pairs: the gate, px per 1000 px)
        self._early: List[list] = []  # per recent frame: its best candidate pairs' lines
        self.v0_after, self.v0_every, self.v0_frames = v0_after, v0_every, v0_frames
        self.associator = Associator()
        # (track a, track b) with a < b -> {'votes': > 0 when a is the person, 'relabel':
        # the labelling in use, 'relabel_votes': > 0 for relabelled frames, 'seen'}
        self.pairs: Dict[Tuple[int, int], dict] = {}
        self.v0: Optional[np.ndarray] = None
        self._frame_v0: Optional[np.ndarray] = None  # the last agreed frame_v0_support
        self._corr: List[Tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.frames = self._since = 0
        self.unpaired: List[int] = []
        self.last_ids: List[int] = []  # the last frame's track id of each person

    def __call__(self, people, track_ids=None) -> Optional[Pairing]:
        """This frame's pairing with the most evidence, or None; ``track_ids``: one per
        person, or None (associated here)."""
        pairs = self.update(people, track_ids)
        return pairs[0] if pairs else None

    def update(self, people, track_ids=None) -> List[Pairing]:
        """Every pairing of this frame: established pairs of tracks that are both here, most
        evidence first, no person in two. ``unpaired`` then holds the indices of the people
        in none (a person whose reflection is out of view, a reflection whose person is,
        someone just come in)."""
        people = [np.asarray(p, dtype=np.float64) for p in people]
        ids = list(track_ids) if track_ids is not None else self.associator(
            people, self._mirror_veto(people) if self.v0 is not None else None)
        self.last_ids = ids  # this frame's track id of each person
        self.frames += 1
        here = set(ids)
        for key in list(self.pairs):
            pair = self.pairs[key]
            pair['votes'] *= self.decay
            # Forgotten once their evidence has decayed away and a track is gone: a long
            # stream makes new track ids for ever, and this loop runs every frame.
            if abs(pair['votes']) < 0.01 and not set(key) <= here:
                del self.pairs[key]
        self.unpaired = list(range(len(people)))
        if len(people) < 2:
            return []
        by_id = dict(zip(ids, range(len(people))))
        geometric = {}
        v0, trusted = self._this_frames_v0(people)
        for r in assign_roles(people, v0, self.max_score):
            a, b = ids[r.real], ids[r.mirror]
            key = (min(a, b), max(a, b))
            pair = self.pairs.setdefault(key, {'votes': 0.0, 'relabel': False, 'seen': 0,
                                               'relabel_votes': 0.0})
            pair['votes'] += 1.0 if a == key[0] else -1.0
            rv = pair.get('relabel_votes', 0.0) * self.decay + \
                (1.0 if r.mirror_relabelled else -1.0)
            pair['relabel_votes'] = float(np.clip(rv, -5.0, 5.0))  # (a change takes ~8)
            pair['relabel'] = r.mirror_relabelled if v0 is not None else \
                pair['relabel_votes'] >= self.relabel_votes
            pair['seen'] += 1
            geometric[key] = r
            if pair['relabel'] == r.mirror_relabelled:  # (a disputed frame: not for v0)
                self._remember(people[r.real], people[r.mirror], r.mirror_relabelled)
        self._update_v0()
        if v0 is not None and geometric:
            # A pair the geometry contradicts (both tracks here, one of them paired with
            # someone else this frame, against a known v0) loses half its votes a frame:
            # after two people cross and their tracks swap, the old pairs' accumulated
            # votes held the wrong pairing for 14+ frames (crowd seed 7, 4 people).
            paired_now = {t for key in geometric for t in key}
            for key, pair in self.pairs.items():
                if key not in geometric and key[0] in by_id and key[1] in by_id and \
                        (key[0] in paired_now or key[1] in paired_now):
                    pair['votes'] *= self.contradicted
        self._reject_off_v0(people, by_id, geometric, trusted)
        # Established pairs whose two tracks are both here, most evidence first, greedily
        # (a track in one pair only).
        live = sorted(((abs(p['votes']), k) for k, p in self.pairs.items()
                       if k[0] in by_id and k[1] in by_id and
                       abs(p['votes']) >= self.min_votes), reverse=True)
        out, used = [], set()
        for _, key in live:
            if key[0] in used or key[1] in used:
                continue
            used |= set(key)
            out.append(self._pairing(key, people, by_id, geometric.get(key)))
        if trusted is not None:
            for i, j in self._few_joint_pairs(people, ids, used, trusted):
                key = (min(ids[i], ids[j]), max(ids[i], ids[j]))
                pair = self.pairs.setdefault(key, {'votes': 0.0, 'relabel': False,
                                                   'seen': 0, 'relabel_votes': 0.0})
                pair['votes'] += 1.0 if ids[i] == key[0] else -1.0
                pair['seen'] += 1
                used |= set(key)
                out.append(Pairing(i, j, ids[i], ids[j], people[j], 'few joints',
                                   abs(pair['votes'])))
        self.unpaired = [i for i in range(len(people)) if ids[i] not in used]
        return out

    def _few_joint_pairs(self, people, ids, used, v0):
        """Pairs the geometric test cannot see, where a known v0 can: a person and a
        reflection, both unpaired, whose two views share 2 or 3 joints (the test needs 4:
        a reflection seen by 4-7 keypoints behind its person often shares fewer), each
        of them on its epipolar line through v0 (every one within ``few_score`` px per 1000
        px of the person's height) and on the v0 side of the person's (the reflection lies
        between the person and v0), and the only such pairing of either. (Held-out crowd
        seeds 24-35, 4 people: 27 of the 42 person-frames not paired right were such
        reflections, tracked but never paired.) Returns [(real index, mirror index)]."""
        if abs(v0[2]) < 1e-12:
            return []  # (v0 at infinity: no side to tell the order by)
        p = v0[:2] / v0[2]
        free = [i for i in range(len(people)) if ids[i] not in used]
        found = []
        for i in free:
            a = people[i]
            height = person_height(a)  # (pair_score's scale)
            for j in free:
                if j == i:
                    continue
                b = people[j][FLIP25]
                ok = (a[:, 2] > 0) & (b[:, 2] > 0)
                if not 2 <= ok.sum() <= 3:
                    continue
                d = epipolar_distance(a[ok, :2], b[ok, :2], v0) * (1000.0 / height)
                nearer = np.linalg.norm(b[ok, :2] - p, axis=1) < \
                    np.linalg.norm(a[ok, :2] - p, axis=1)
                if d.max() <= self.few_score and nearer.all():
                    found.append((i, j))
        reals = [i for i, _ in found]
        mirrors = [j for _, j in found]
        roles = set(reals) & set(mirrors)  # (one detection both a person and a reflection)
        return [(i, j) for i, j in found if reals.count(i) == 1 and mirrors.count(j) == 1
                and i not in roles and j not in roles]

    def _this_frames_v0(self, people):
        """The v0 this frame's roles are decided with, and the same when several pairs
        agree on it (else None): the correspondences' v0 once known. Before it: this
        frame's consensus, the one recent frames agree on (:meth:`_early_v0`), or the last
        frame's where two pairs or more agreed (the mirror is static; one frame's
        detections may be too noisy for any pair's own v0: crowd seed 8, frame 1)."""
        if self.v0 is not None:
            return self.v0, self.v0
        if len(people) < 3:
            return self._frame_v0, None
        free = []
        v0, support = frame_v0_support(people, out_candidates=free)
        early = self._early_v0(people, free)
        if len(support) >= 2:
            self._frame_v0 = v0
            return v0, v0
        if early is not None:
            self._frame_v0 = early
            return early, early
        return (v0 if self._frame_v0 is None else self._frame_v0), None

    def _early_v0(self, people, free, keep=3):
        """Before v0 is known, with one pair in view: the v0 that pairs of recent frames
        agree on. A person and their own reflection meet at the same v0 frame after frame;
        a person and someone else's reflection, or two people, each frame somewhere else.
        Each of this frame's ``keep`` best candidate pairs proposes its own v0; one that
        puts a candidate pair of at least ``early_agree`` of the last ``early_frames``
        frames within half of max_score (px per 1000 px) is returned, the one with the most
        support (sum of max_score - the frame's best score). (Crowd seed 29, 4 people with
        occlusion: one pair in view, under 13 keypoints; a person with someone else's
        reflection met best in frame 0 and held the pairing for 19 frames, while the right
        pair's own v0 stayed within 2% of where it was.) Returns (3,) or None."""
        entries = []
        for score, i, j, v in free[:keep]:
            if score > self.max_score:
                continue
            a, bb = people[i], people[j][FLIP25]
            ok = (a[:, 2] > 0) & (bb[:, 2] > 0)
            h = max(float(np.ptp(a[a[:, 2] > 0, 1])), float(np.ptp(bb[bb[:, 2] > 0, 1])), 1.0)
            entries.append((a[ok, :2], bb[ok, :2], 1000.0 / h, v))
        self._early = (self._early + [entries])[-self.early_frames:]
        best, best_support = None, 0.0
        proposals = [e[3] for e in entries] + ([] if self._frame_v0 is None else
                                              [self._frame_v0])
        for v in proposals:
            agree, support = 0, 0.0
            for frame in self._early:
                scores = [float(np.median(epipolar_distance(a, b, v))) * sc
                          for a, b, sc, _ in frame]
                if scores and min(scores) <= 0.5 * self.max_score:
                    agree += 1
                    support += self.max_score - min(scores)
            if agree >= self.early_agree and support > best_support:
                best, best_support = v, support
        return best

    def _mirror_veto(self, people):
        """The associator's veto: a detection may not take a track whose established
        pair's other track is already matched this frame (nearer, so first) to a detection
        it does not pair with (off the known v0's epipolar lines by more than ``rejected`` x
        max_score, in the pair's roles and labelling). Identity through the mirror: the well
        seen half of a pair keeps the other half's id. (Held-out crowd seed 69, 4 people
        within 130 px: two people seen by 4-8 joints each took each other's ids 4 times in 5
        frames while their reflections, seen by 21-24, kept theirs.)"""
        partner = {}
        for key, pair in self.pairs.items():
            if abs(pair['votes']) >= self.min_votes:
                for t, u in (key, key[::-1]):
                    if t not in partner or abs(pair['votes']) > abs(partner[t][1]['votes']):
                        partner[t] = (u, pair, key)

        def veto(i, tid, ids):
            if tid not in partner:
                return False
            u, pair, key = partner[tid]
            if u not in ids:
                return False
            j = ids.index(u)
            real_t = key[0] if pair['votes'] > 0 else key[1]
            real, mirror = (people[i], people[j]) if tid == real_t else (people[j], people[i])
            score, _ = pair_score(real, mirror, IDENTITY if pair['relabel'] else FLIP25,
                                  self.v0)
            return bool(np.isfinite(score) and score > self.rejected * self.max_score)
        return veto

    def _reject_off_v0(self, people, by_id, geometric, v0):
        """A pair far off the epipolar lines of ``v0`` (the known one, or one several
        pairs agree on) this frame (``rejected`` x max_score, in its labelling and
        roles) is not a person and their reflection: it
        loses half its votes. Two people, or a person and someone else's reflection, paired
        before v0 was known were otherwise kept by their votes while the geometry accepted
        no pair of theirs (crowd seed 29, 4 people with occlusion: 16 frames)."""
        if v0 is None:
            return
        for key, pair in self.pairs.items():
            if key in geometric or key[0] not in by_id or key[1] not in by_id or \
                    abs(pair['votes']) < self.min_votes:
                continue
            real_t, mirror_t = key if pair['votes'] > 0 else key[::-1]
            labelling = IDENTITY if pair['relabel'] else FLIP25
            score, _ = pair_score(people[by_id[real_t]], people[by_id[mirror_t]], labelling,
                                  v0)
            if np.isfinite(score) and score > self.rejected * self.max_score:
                pair['votes'] *= self.contradicted

    def _pairing(self, key, people, by_id, r):
        pair = self.pairs[key]
        real_t, mirror_t = key if pair['votes'] > 0 else key[::-1]
        real, mirror = by_id[real_t], by_id[mirror_t]
        relabel = pair['relabel']  # (this frame's, or the pair's votes': update)
        kp = people[mirror][FLIP25] if relabel else people[mirror]
        return Pairing(real, mirror, real_t, mirror_t, kp,
                       'geometry' if r is not None and r.real == real else 'tracks',
                       abs(pair['votes']))

    def _remember(self, real, mirror, relabelled):
        m = (mirror[FLIP25] if relabelled else mirror)[FLIP25]
        ok = (real[:, 2] > 0) & (m[:, 2] > 0)
        self._corr.append((real[ok, :2], m[ok, :2], np.minimum(real[ok, 2], m[ok, 2])))
        self._corr = self._corr[-self.v0_frames:]

    def _update_v0(self):
        self._since += 1
        if len(self._corr) < self.v0_after or (self.v0 is not None and
                                               self._since < self.v0_every):
            return
        self._since = 0
        from mirror_pose_ros.geometry.vanishing import estimate_vanishing_point
        a, b, w = (np.concatenate(x) for x in zip(*self._corr))
        try:  # a light RANSAC: this runs inside a live frame (~10 ms)
            self.v0 = estimate_vanishing_point(a, b, w, iterations=100, seed=self.frames).v
        except ValueError:
            pass


def pair_clip(frames_people, frames_ids=None, v0=None, both_ways=True, **kw):
    """Roles for a whole clip: list of Pairing or None per frame.

    Forward as live; with ``both_ways``, frames the forward pass left unpaired (the first
    ones, before a pair was established) are taken from a backward pass. ``v0``: the mirror
    normal's vanishing point when known (a whole-clip estimate)."""
    ids = frames_ids or [None] * len(frames_people)

    def run(order):
        tracker = RoleTracker(**kw)
        tracker.v0 = v0
        return {t: tracker(frames_people[t], ids[t]) for t in order}

    out = run(range(len(frames_people)))
    if both_ways and any(r is None for r in out.values()):
        back = run(reversed(range(len(frames_people))))
        out = {t: out[t] if out[t] is not None else back[t] for t in out}
    return [out[t] for t in range(len(frames_people))]

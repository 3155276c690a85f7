"""Pair ids for several people: slot k holds personIDs 2k (the person) and 2k + 1 (the
reflection, as a detector labels it); people in no pair are 100 + their track id.

The one numbering that ``mirror-pose detect`` writes, that a folder of ID-less crowd
annotations (OpenPose's, any detector's) is given before fitting, and that the live
folder source publishes as track ids: each pair keeps its slot while it is tracked
(:class:`~mirror_pose_ros.io.annotations.PairSlots`), so one id follows one person.
"""

from typing import List, Tuple

import numpy as np

from mirror_pose_ros.detect.pairing import RoleTracker
from mirror_pose_ros.geometry.calibration import pairs_from_frames, slot_pairs
from mirror_pose_ros.io.annotations import Frame, PairSlots, Person
from mirror_pose_ros.io.observations import Entry

UNPAIRED_ID = 100


def slotted(kps, ids, pairs, slots):
    """[(person id, keypoints (25, 3))] of one frame: each pair under its slot's ids, then
    the people in no pair. kps: the frame's people; ids: their track ids (None: their
    index); pairs: the frame's pairings (RoleTracker.update); slots: a PairSlots."""
    out, used = [], set()
    for slot, pair in slots.assign(pairs):
        out += [(2 * slot, kps[pair.real]), (2 * slot + 1, pair.mirror_kp)]
        used |= {pair.real, pair.mirror}
    out += [(UNPAIRED_ID + (ids[k] if ids[k] is not None else k), kps[k])
            for k in range(len(kps)) if k not in used]
    return out


def needs_slots(frames: List[Frame]) -> bool:
    """True for a folder of several people without ids: no person has an id, and some
    frame holds more than a person and a reflection."""
    return all(p.person_id is None for fr in frames for p in fr.people) and \
        any(len(fr.people) > 2 for fr in frames)


def slot_frames(frames: List[Frame]) -> Tuple[List[Frame], dict]:
    """The frames with every person given a pair id over time (tracks and votes, one shared
    mirror: detect/pairing.py's RoleTracker, as the live path pairs the keypoints topic).
    Returns (new frames, stats: pairs found, people left unpaired, frames with no pair)."""
    tracker, slots = RoleTracker(), PairSlots()
    out, stats = [], {'pairs': 0, 'unpaired': 0, 'frames_without_pair': 0}
    for fr in frames:
        kps = [np.asarray(p.keypoints, dtype=np.float64) for p in fr.people]
        pairs = tracker.update(kps)
        people = slotted(kps, tracker.last_ids, pairs, slots)
        stats['pairs'] += len(pairs)
        stats['unpaired'] += len(kps) - 2 * len(pairs)
        stats['frames_without_pair'] += not pairs
        out.append(Frame(name=fr.name, path=fr.path, image_size=fr.image_size,
                         people=[Person(kp, pid) for pid, kp in people], image=fr.image,
                         K=fr.K, vanish_lines=fr.vanish_lines, extras=dict(fr.extras),
                         repairs=fr.repairs))
    return out, stats


def folder_entries(frames: List[Frame]):
    """Every pair of every frame of a folder, as the observation topic carries them:
    ([(frame name, [Entry(slot, 'pair', real, mirror), ...])], errors). An ID-less crowd is
    paired first (:func:`slot_frames`); one ID-less pair a frame is paired over the clip
    (geometry.calibration.pairs_from_frames); slots k >= 1 from their ids 2k / 2k + 1.
    A frame with no pair is in ``errors`` ({frame, reason})."""
    if needs_slots(frames):
        frames, _ = slot_frames(frames)
    first, _, errors = pairs_from_frames(frames)
    by_frame = {name: [Entry(0, 'pair', real, mirror)] for name, real, mirror in first}
    for k, pairs in sorted(slot_pairs(frames).items()):
        for name, real, mirror in pairs:
            by_frame.setdefault(name, []).append(Entry(k, 'pair', real, mirror))
    errors = [e for e in errors if e['frame'] not in by_frame]
    return [(fr.name, by_frame[fr.name]) for fr in frames if fr.name in by_frame], errors

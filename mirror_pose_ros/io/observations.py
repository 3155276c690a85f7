"""The ``observation`` topic's point layout, ROS-free (msg_docs/observation.md).

* One pair, the original contract: exactly 50 points, the person's BODY_25 keypoints then
  the reflection's (detector labels). Read as track 0.
* Several people: blocks of 51 points, one per tracked entry: a header point (x = track id,
  an integer >= 0; y = kind: 0 a person with their reflection, 1 someone unpaired, role
  unknown; z = -1, which no keypoint has), then 25 points of the person and 25 of the
  reflection (an unpaired detection in the first 25, zeros in the second).

Shapes: points (N, 3) float x, y, z (pixels and confidence for keypoints).
"""

from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from mirror_pose_ros.validation import check_keypoints, InputError

BODY25 = 25
BLOCK = 2 * BODY25 + 1
KINDS = {0: 'pair', 1: 'unpaired'}
HEADER_Z = -1.0


@dataclass
class Entry:
    """One tracked entry of an observation: ``real`` (25, 3) (an unpaired detection's
    keypoints for kind 'unpaired'), ``mirror`` (25, 3) or None."""

    track: int
    kind: str
    real: np.ndarray
    mirror: Optional[np.ndarray]


def encode(entries: List[Entry]) -> np.ndarray:
    """Points (N, 3) of entries: the 50-point form for one pair of track 0 (what every
    consumer has read), the 51-point blocks otherwise."""
    if len(entries) == 1 and entries[0].kind == 'pair' and entries[0].track == 0:
        return np.concatenate([entries[0].real, entries[0].mirror]).astype(np.float64)
    code = {v: k for k, v in KINDS.items()}
    blocks = []
    for e in entries:
        if e.kind not in code or int(e.track) != e.track or e.track < 0:
            raise ValueError(f'observation entry: bad kind {e.kind!r} or track {e.track!r}')
        mirror = np.zeros((BODY25, 3)) if e.mirror is None else e.mirror
        blocks.append(np.concatenate([[[float(e.track), float(code[e.kind]), HEADER_Z]],
                                      e.real, mirror]))
    return np.concatenate(blocks).astype(np.float64) if blocks else np.zeros((0, 3))


def decode(points, image_size=None, repairs=None) -> List[Entry]:
    """Entries of an observation's points (N, 3); InputError (naming the field) when the
    layout or the values are wrong: not 50 points nor whole 51-point blocks, a header
    without z = -1, a kind or track id that is not one, a track id twice, keypoints that
    :func:`~mirror_pose_ros.validation.check_keypoints` refuses (its confidence repairs
    counted in ``repairs``)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(pts)
    if n == 2 * BODY25:
        kp = check_keypoints(pts.reshape(2, BODY25, 3), image_size, 'keypoints', repairs)
        kp = kp.reshape(-1, 3)
        return [Entry(0, 'pair', kp[:BODY25], kp[BODY25:])]
    if n == 0 or n % BLOCK:
        raise InputError('observation points', f'{n} points: neither one pair (50) nor '
                         f'whole blocks of {BLOCK} (header + person + reflection)')
    blocks = pts.reshape(-1, BLOCK, 3)
    head = blocks[:, 0]
    if not np.all(head[:, 2] == HEADER_Z):
        raise InputError('observation header', f'block header z must be {HEADER_Z}')
    if not np.all(np.isfinite(head)) or np.any(head[:, 0] < 0) or \
            np.any(head[:, 0] != np.round(head[:, 0])) or np.any(head[:, 0] > 2 ** 31):
        raise InputError('observation header', 'track ids must be integers >= 0')
    if np.any([int(k) not in KINDS for k in head[:, 1]]) or \
            np.any(head[:, 1] != np.round(head[:, 1])):
        raise InputError('observation header', f'kind must be one of {sorted(KINDS)}')
    tracks = head[:, 0].astype(int)
    if len(set(tracks.tolist())) != len(tracks):
        raise InputError('observation header', 'a track id appears twice')
    kp = check_keypoints(blocks[:, 1:], image_size, 'keypoints', repairs)
    out = []
    for t, k, b in zip(tracks, head[:, 1].astype(int), kp):
        kind = KINDS[k]
        out.append(Entry(int(t), kind, b[:BODY25], b[BODY25:] if kind == 'pair' else None))
    return out


def primary(entries: List[Entry]) -> Optional[Entry]:
    """The pair of the lowest track id (the one the single-pair outputs carry), or None."""
    pairs = [e for e in entries if e.kind == 'pair']
    return min(pairs, key=lambda e: e.track) if pairs else None

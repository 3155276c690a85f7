"""Reading and writing 2D keypoint annotation folders.

* EasyMocap layout: one JSON per frame, ``{"filename", "height", "width", "annots":
  [{"personID", "bbox": [x0, y0, x1, y1, c], "keypoints": 25 x [x, y, c]}]}``, optionally
  ``"K"`` (3 x 3) and ``"vanish_line"`` (three lists of segments ``[[x, y, c], [x, y, c]]``:
  directions parallel to the mirror, perpendicular to it, and vertical);
* OpenPose layout: ``{"people": [{"pose_keypoints_2d": [x, y, c, ...]}]}`` with BODY_25,
  COCO-18 or COCO-17 keypoints (converted to BODY_25).

Writes are atomic (temporary file + rename).
"""

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

import numpy as np

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.validation import check_camera, check_keypoints, InputError, Repairs

# OpenPose COCO-18 order -> BODY_25 names.
COCO18 = ['nose', 'neck', 'right_shoulder', 'right_elbow', 'right_wrist', 'left_shoulder',
          'left_elbow', 'left_wrist', 'right_hip', 'right_knee', 'right_ankle', 'left_hip',
          'left_knee', 'left_ankle', 'right_eye', 'left_eye', 'right_ear', 'left_ear']


class AnnotationError(ValueError):
    """An annotation file that cannot be used (the message names the file)."""


@dataclass
class Person:
    """One detected person: keypoints (25, 3) BODY_25 pixels + confidence; id or None."""

    keypoints: np.ndarray
    person_id: Optional[int] = None


@dataclass
class Frame:
    """One annotation file."""

    name: str                       # file name without extension
    path: str
    image_size: Optional[tuple]     # (width, height) or None
    people: List[Person]
    image: Optional[str] = None     # the image file it annotates
    repairs: Optional[Repairs] = None  # confidences clamped into [0, 1] while reading
    K: Optional[np.ndarray] = None
    vanish_lines: Optional[list] = None  # three lists of (2, 3) segments, or None
    extras: dict = field(default_factory=dict)


def _numbers(value, where):
    """A float64 array of a JSON value that must hold numbers only (nested lists of them):
    strings, booleans, objects and nulls are refused, naming ``where``."""
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, list):
            stack.extend(v)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            raise AnnotationError(f'{where}: expected numbers, found {type(v).__name__} '
                                  f'{str(v)[:20]!r}')
    try:
        return np.asarray(value, dtype=np.float64)
    except ValueError as exc:  # ragged lists
        raise AnnotationError(f'{where}: not a regular array of numbers ({exc})') from None


def _integer(value, where, minimum=None):
    """A JSON integer (1.0 is accepted, "1" and true are not), at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not float(value).is_integer():
        raise AnnotationError(f'{where}: expected an integer, found '
                              f'{type(value).__name__} {str(value)[:20]!r}')
    if minimum is not None and value < minimum:
        raise AnnotationError(f'{where}: {int(value)} is below {minimum}')
    return int(value)


def _person_id(value, where):
    """personID: an integer (negative or null: no id)."""
    if value is None:
        return None
    if isinstance(value, list) and len(value) <= 1:  # OpenPose writes [id] or [-1]
        return _person_id(value[0], where) if value else None
    pid = _integer(value, where)
    return None if pid < 0 else pid


def _list(value, where):
    if value is None:
        return []
    if not isinstance(value, list):
        raise AnnotationError(f'{where}: expected a list, found {type(value).__name__}')
    return value


def to_body25(flat_or_array, where, repairs=None):
    """BODY_25 (25, 3) from BODY_25, COCO-18 or COCO-17 keypoints (flat or (K, 3));
    confidences outside [0, 1] clamped, counted in ``repairs``."""
    arr = flat_or_array if isinstance(flat_or_array, np.ndarray) else \
        _numbers(flat_or_array, f'{where} keypoints')
    if arr.ndim == 1:
        if arr.size % 3:
            raise AnnotationError(f'{where}: keypoint list length {arr.size} is not a '
                                  'multiple of 3')
        arr = arr.reshape(-1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise AnnotationError(f'{where}: keypoints must be (K, 3), got {arr.shape}')
    try:
        arr = check_keypoints(arr, repairs=repairs, where=where)
    except InputError as exc:
        raise AnnotationError(f'{where} {exc}') from None
    k = arr.shape[0]
    if k == 25:
        return arr
    if k == 17:
        return kpfmt.coco17_to_body25(arr)
    if k == 18:
        out = np.zeros((25, 3))
        for i, name in enumerate(COCO18):
            out[kpfmt.BODY25.index(name)] = arr[i]
        hips = [kpfmt.BODY25.index('right_hip'), kpfmt.BODY25.index('left_hip')]
        if np.all(out[hips, 2] > 0):
            mid = kpfmt.BODY25.index('mid_hip')
            out[mid, :2] = out[hips, :2].mean(0)
            out[mid, 2] = out[hips, 2].min()
        return out
    raise AnnotationError(f'{where}: {k} keypoints per person; expected 25 (BODY_25), '
                          '18 (COCO-18) or 17 (COCO-17)')


def read_frame(path):
    """Read one EasyMocap- or OpenPose-layout JSON file into a :class:`Frame`."""
    path = Path(path)
    try:
        with open(path) as fh:
            data = json.load(fh)
    except (OSError, UnicodeDecodeError) as exc:
        raise AnnotationError(f'{path}: cannot read ({exc})') from exc
    except json.JSONDecodeError as exc:
        raise AnnotationError(f'{path}: malformed JSON ({exc.msg} at line {exc.lineno})') \
            from exc
    if not isinstance(data, dict):
        raise AnnotationError(f'{path}: expected a JSON object')
    people, repairs = [], Repairs()
    if 'annots' in data:
        key, kp_key, id_keys = 'annots', 'keypoints', ('personID', 'id')
    elif 'people' in data:
        key, kp_key, id_keys = 'people', 'pose_keypoints_2d', ('person_id',)
    else:
        raise AnnotationError(f'{path}: neither EasyMocap "annots" nor OpenPose "people"')
    for i, ann in enumerate(_list(data[key], f'{path}: {key}')):
        where = f'{path}: {key}[{i}]'
        if not isinstance(ann, dict) or kp_key not in ann:
            raise AnnotationError(f'{where} has no {kp_key}')
        pid = _person_id(next((ann[k] for k in id_keys if k in ann), None),
                         f'{where} {id_keys[0]}')
        people.append(Person(to_body25(ann[kp_key], where, repairs), pid))
    size = None
    if 'width' in data or 'height' in data:
        size = (_integer(data.get('width'), f'{path}: width', 1),
                _integer(data.get('height'), f'{path}: height', 1))
    K = _numbers(data['K'], f'{path}: K') if data.get('K') is not None else None
    if K is not None and K.shape != (3, 3):
        raise AnnotationError(f'{path}: K must be 3 x 3, got {K.shape}')
    if K is not None and size is not None:
        try:
            check_camera(K, size, 'K')
        except InputError as exc:
            raise AnnotationError(f'{path}: {exc}') from None
    lines = data.get('vanish_line')
    if lines is not None:
        try:
            lines = [_numbers(group, f'{path}: vanish_line').reshape(-1, 2, 3) if len(group)
                     else np.zeros((0, 2, 3)) for group in _list(lines, f'{path}: vanish_line')]
        except (ValueError, TypeError) as exc:
            if isinstance(exc, AnnotationError):
                raise
            raise AnnotationError(f'{path}: vanish_line must be lists of [[x, y, c], '
                                  f'[x, y, c]] segments ({exc})') from exc
    image = data.get('filename')
    return Frame(name=path.stem, path=str(path), image_size=size, people=people,
                 image=image if isinstance(image, str) else None, K=K, vanish_lines=lines,
                 repairs=repairs or None)


def list_annotation_files(folder):
    """The JSON files of an annotation folder (or of its ``annots/`` subfolder), sorted."""
    folder = Path(folder)
    if not folder.is_dir():
        raise AnnotationError(f'{folder}: not a folder')
    if (folder / 'annots').is_dir() and not any(folder.glob('*.json')):
        folder = folder / 'annots'
    files = sorted(folder.glob('*.json'))
    if not files:
        raise AnnotationError(f'{folder}: no .json annotation files')
    return files


def read_folder(folder):
    """All frames of a folder. Returns (frames, errors); unreadable files are errors."""
    frames, errors = [], []
    for path in list_annotation_files(folder):
        try:
            frames.append(read_frame(path))
        except AnnotationError as exc:
            errors.append({'frame': path.stem, 'file': str(path), 'reason': str(exc)})
    return frames, errors


def folder_repairs(frames):
    """The confidence repairs of a folder's frames together (:class:`~mirror_pose_ros.
    validation.Repairs`; each first example names its file)."""
    out = Repairs()
    for fr in frames:
        if fr.repairs:
            out.merge(fr.repairs)
    return out


class PairSlots:
    """Pair slots for the annotation ids (slot k: personID 2k the person, 2k + 1 the
    reflection): a pair keeps its slot while it is tracked; a new pair takes the lowest slot
    not in use this frame (so one person whose track broke keeps slot 0, and a clip of one
    pair is written 0 / 1 throughout). ``mirror-pose detect`` (the detector's tracks) and a
    capture's refit (the live tracks, :func:`~mirror_pose_ros.io.capture.
    capture_to_annotations`) number their pairs by this one rule."""

    def __init__(self):
        self.slot_of = {}  # pair (the person's track id) -> slot

    def assign_tracks(self, tracks):
        """{track id: slot} for this frame's pairs, given by their person's track ids (new
        ones take free slots in the order given)."""
        taken = {self.slot_of[t] for t in tracks if t in self.slot_of}
        out = {}
        for track in tracks:
            slot = self.slot_of.get(track)
            if slot is None:
                slot = next(k for k in range(len(tracks) + len(taken) + 1) if k not in taken)
                for old in [t for t, k in self.slot_of.items() if k == slot]:
                    del self.slot_of[old]  # (a pair gone: its slot passes on)
                self.slot_of[track] = slot
                taken.add(slot)
            out[track] = slot
        return out

    def assign(self, pairs):
        """[(slot, pairing)] for this frame's pairings (detect.pairing.Pairing)."""
        slot = self.assign_tracks([p.real_track for p in pairs])
        return sorted(((slot[p.real_track], p) for p in pairs), key=lambda item: item[0])


def atomic_write_json(path, obj, indent=1):
    """Write JSON through a temporary file in the same folder, then rename. ``indent``
    None writes one line with the C encoder (per-frame files: 10x faster to write)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'w') as fh:
            fh.write(json.dumps(obj, indent=indent))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def bbox_of(kp):
    """[x0, y0, x1, y1, 1] of the visible keypoints (zeros when none)."""
    vis = kp[kp[:, 2] > 0]
    if not len(vis):
        return [0.0, 0.0, 0.0, 0.0, 0.0]
    return [float(vis[:, 0].min()), float(vis[:, 1].min()), float(vis[:, 0].max()),
            float(vis[:, 1].max()), 1.0]


def write_easymocap_frame(path, image_name, image_size, people, K=None, vanish_lines=None,
                          extra=None):
    """One EasyMocap annotation JSON. people: list of (person_id, keypoints (25, 3));
    ``extra``: more top-level keys (readers ignore them)."""
    obj = {'filename': image_name, 'height': int(image_size[1]), 'width': int(image_size[0]),
           'annots': [{'personID': int(pid), 'bbox': bbox_of(np.asarray(kp)),
                       'keypoints': np.asarray(kp).tolist(), 'isKeyframe': False}
                      for pid, kp in people],
           'isKeyframe': False}
    if K is not None:
        obj['K'] = np.asarray(K).tolist()
    if vanish_lines is not None:
        obj['vanish_line'] = [np.asarray(g).round(3).tolist() for g in vanish_lines]
    obj.update(extra or {})
    atomic_write_json(path, obj)

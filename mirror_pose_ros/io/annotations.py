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
    K: Optional[np.ndarray] = None
    vanish_lines: Optional[list] = None  # three lists of (2, 3) segments, or None
    extras: dict = field(default_factory=dict)


def to_body25(flat_or_array, where):
    """BODY_25 (25, 3) from BODY_25, COCO-18 or COCO-17 keypoints (flat or (K, 3))."""
    arr = np.asarray(flat_or_array, dtype=np.float64)
    if arr.ndim == 1:
        if arr.size % 3:
            raise AnnotationError(f'{where}: keypoint list length {arr.size} is not a '
                                  'multiple of 3')
        arr = arr.reshape(-1, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise AnnotationError(f'{where}: keypoints must be (K, 3), got {arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise AnnotationError(f'{where}: keypoints contain NaN or inf')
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
    people = []
    if 'annots' in data:
        for i, ann in enumerate(data['annots'] or []):
            if 'keypoints' not in ann:
                raise AnnotationError(f'{path}: annots[{i}] has no keypoints')
            pid = ann.get('personID', ann.get('id'))
            people.append(Person(to_body25(ann['keypoints'], f'{path} annots[{i}]'),
                                 None if pid is None or int(pid) < 0 else int(pid)))
    elif 'people' in data:
        for i, p in enumerate(data['people'] or []):
            if 'pose_keypoints_2d' not in p:
                raise AnnotationError(f'{path}: people[{i}] has no pose_keypoints_2d')
            pid = p.get('person_id')
            if isinstance(pid, list):
                pid = pid[0] if pid else None
            people.append(Person(to_body25(p['pose_keypoints_2d'], f'{path} people[{i}]'),
                                 None if pid is None or int(pid) < 0 else int(pid)))
    else:
        raise AnnotationError(f'{path}: neither EasyMocap "annots" nor OpenPose "people"')
    size = None
    if 'width' in data and 'height' in data:
        size = (int(data['width']), int(data['height']))
    K = np.asarray(data['K'], dtype=np.float64) if data.get('K') is not None else None
    if K is not None and K.shape != (3, 3):
        raise AnnotationError(f'{path}: K must be 3 x 3, got {K.shape}')
    lines = data.get('vanish_line')
    if lines is not None:
        try:
            lines = [np.asarray(group, dtype=np.float64).reshape(-1, 2, 3) if len(group) else
                     np.zeros((0, 2, 3)) for group in lines]
        except (ValueError, TypeError) as exc:
            raise AnnotationError(f'{path}: vanish_line must be lists of [[x, y, c], '
                                  f'[x, y, c]] segments ({exc})') from exc
    return Frame(name=path.stem, path=str(path), image_size=size, people=people,
                 image=data.get('filename'), K=K, vanish_lines=lines)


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


def atomic_write_json(path, obj):
    """Write JSON through a temporary file in the same folder, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'w') as fh:
            json.dump(obj, fh, indent=1)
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

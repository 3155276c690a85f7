"""BlazePose (MediaPipe Pose, Apache-2.0) for several people: the two ``.tflite`` models the
``mediapipe==0.10.21`` wheel ships, run in the LiteRT interpreter without MediaPipe's graph.

MediaPipe's own Pose solution follows one person; a mirror frame holds at least two, and the
reflection is often small (a quarter of the image height) or seen from the back. So:

* **search** (person detector, 224 x 224, 2254 SSD anchors): on the whole frame letterboxed
  and on overlapping square tiles of it (side = the image's short side, and half that), so
  that a small far reflection is big enough in some tile; weighted non-maximum suppression
  merges what the tiles found. A search runs while fewer than ``max_people`` are tracked
  (one tile set per frame, round-robin, to bound a frame's cost) and every
  ``redetect_every`` frames otherwise: then, with everyone tracked, one square a frame
  (the whole frame, then the next tile set's squares), so that a periodic look for
  newcomers adds ~6 ms to a few frames instead of 50-130 ms to one (a live stream's
  latency tail).
* **tracks** (landmark model, 256 x 256 crop of a rotated square): each tracked person's
  region for the next frame comes from this frame's landmarks (BlazePose's own alignment
  points: hip centre and the full-body circle), so a person is followed through spins and
  flips that the upright-biased detector misses. A track ends when the landmark model's
  presence score drops below ``min_presence``; two tracks on one body merge.

Shapes: image (H, W, 3) uint8 RGB; :class:`Person` keypoints (33, 3) pixel x, y and
visibility in [0, 1]; ``body25`` (25, 3).
"""

import dataclasses
import importlib.util
import os
from dataclasses import dataclass, field
from typing import List, Optional

import cv2
import numpy as np

from mirror_pose_ros.detect.layouts import to_body25

DETECTOR_FILE = 'modules/pose_detection/pose_detection.tflite'
LANDMARK_FILE = 'modules/pose_landmark/pose_landmark_full.tflite'
DET_SIZE, LM_SIZE = 224, 256
ROI_SCALE = 1.25  # MediaPipe's rect transformation of the alignment circle


def model_dir():
    """Folder of the mediapipe wheel's model files (the package is never imported)."""
    spec = importlib.util.find_spec('mediapipe')
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError('the BlazePose weights come with the mediapipe==0.10.21 wheel '
                                '(installed by make, --no-deps): not installed')
    return spec.submodule_search_locations[0]


def ssd_anchors():
    """(2254, 2) anchor centres (normalised x, y) of MediaPipe's pose detector: strides
    8, 16, 32, 32, 32 (the three 32s share a grid: 6 anchors a cell), 2 per layer."""
    out = []
    for stride, per_cell in ((8, 2), (16, 2), (32, 6)):
        n = DET_SIZE // stride
        ys, xs = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n,
                             indexing='ij')
        cells = np.stack([xs.ravel(), ys.ravel()], 1)
        out.append(np.repeat(cells, per_cell, axis=0))
    return np.concatenate(out)


def _interpreter(path, threads):
    from ai_edge_litert.interpreter import Interpreter
    try:
        it = Interpreter(model_path=path, num_threads=threads)
    except (ValueError, RuntimeError) as exc:
        raise RuntimeError(f'{path}: not a readable TFLite model ({exc})') from None
    it.allocate_tensors()
    return it


@dataclass
class Roi:
    """A rotated square in image pixels: centre, side, rotation (radians; 0 = upright)."""

    cx: float
    cy: float
    side: float
    angle: float

    @staticmethod
    def from_alignment(centre, scale_point):
        """MediaPipe's rule: the circle through ``scale_point`` around ``centre`` (hip
        centre), rotated so that centre -> scale_point points up, scaled 1.25."""
        d = np.asarray(scale_point, float) - np.asarray(centre, float)
        angle = np.pi / 2 - np.arctan2(-d[1], d[0])
        angle = (angle + np.pi) % (2 * np.pi) - np.pi
        return Roi(float(centre[0]), float(centre[1]),
                   float(2 * np.linalg.norm(d) * ROI_SCALE), float(angle))

    def crop_to_image(self, size):
        """(2, 3) affine map of crop pixels (size x size) to image pixels."""
        c, s = np.cos(self.angle), np.sin(self.angle)
        k = self.side / size
        a = k * np.array([[c, -s], [s, c]])
        t = np.array([self.cx, self.cy]) - a @ np.array([size / 2, size / 2])
        return np.hstack([a, t[:, None]])

    def extrapolate(self, previous, damping=0.8):
        """This region moved on by its change since ``previous`` (x ``damping``)."""
        turn = (self.angle - previous.angle + np.pi) % (2 * np.pi) - np.pi
        grow = np.clip(self.side / previous.side, 0.8, 1.25) ** damping
        return Roi(self.cx + damping * (self.cx - previous.cx),
                   self.cy + damping * (self.cy - previous.cy), float(self.side * grow),
                   float((self.angle + damping * turn + np.pi) % (2 * np.pi) - np.pi))

    def same_body(self, other, near=0.25, ratio=1.6):
        """Centres (hips) within ``near`` x the larger side and sides within ``ratio``.
        (Not the boxes' overlap: the regions are 2.5 body radii wide, so the person and a
        reflection close behind them overlap a lot.)"""
        big, small = max(self.side, other.side), min(self.side, other.side)
        return np.hypot(self.cx - other.cx, self.cy - other.cy) < near * big and \
            big < ratio * small

    def box(self):
        """Axis-aligned [x0, y0, x1, y1] around the rotated square."""
        h = 0.5 * self.side * (abs(np.cos(self.angle)) + abs(np.sin(self.angle)))
        return np.array([self.cx - h, self.cy - h, self.cx + h, self.cy + h])


def iou(a, b):
    """IoU of [x0, y0, x1, y1] boxes."""
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def weighted_nms(boxes, scores, extra, threshold=0.3):
    """MediaPipe's weighted NMS: each cluster (IoU > threshold with its best) is replaced
    by the score-weighted mean of its boxes and ``extra`` rows. Returns (box, score, extra)
    best first."""
    order = list(np.argsort(-scores))
    out = []
    while order:
        best = order[0]
        cluster = [i for i in order if iou(boxes[best], boxes[i]) > threshold]
        w = scores[cluster][:, None]
        out.append(((boxes[cluster] * w).sum(0) / w.sum(), float(scores[best]),
                    (extra[cluster] * w).sum(0) / w.sum()))
        order = [i for i in order if i not in cluster]
    return out


@dataclass
class Person:
    """One tracked person: BlazePose's 33 landmarks (pixels, visibility) and BODY_25."""

    track_id: int
    keypoints: np.ndarray          # (33, 3)
    presence: float
    roi: Roi                       # the region for the next frame (predicted)
    age: int = 0
    body25: np.ndarray = field(default=None, repr=False)
    aligned: Optional[Roi] = field(default=None, repr=False)  # this frame's, unpredicted

    def box(self):
        """[x0, y0, x1, y1] of the visible landmarks (all of them when < 4 are)."""
        vis = self.keypoints[self.keypoints[:, 2] > 0.3]
        pts = vis if len(vis) >= 4 else self.keypoints
        return np.r_[pts[:, :2].min(0), pts[:, :2].max(0)]


class BlazePose:
    """Multi-person BlazePose on the CPU (LiteRT). ``__call__(image)`` -> list of
    :class:`Person`, in track order; tracks carry over between calls (one video)."""

    name = 'blazepose'

    def __init__(self, max_people=2, min_score=0.5, min_presence=0.5, redetect_every=15,
                 threads=1, folder=None):
        folder = folder or model_dir()
        self.det = _interpreter(os.path.join(folder, DETECTOR_FILE), threads)
        self.lm = _interpreter(os.path.join(folder, LANDMARK_FILE), threads)
        self.anchors = ssd_anchors()
        self.max_people, self.min_score = max_people, min_score
        self.min_presence, self.redetect_every = min_presence, redetect_every
        self.tracks: List[Person] = []
        self.frame = self.next_id = self.tile_cursor = 0
        self.pending = []  # squares (x0, y0, side) of a periodic search, one a frame
        self.calls = {'detector': 0, 'landmarks': 0}

    def reset(self):
        """Forget the tracks (a new video)."""
        self.tracks, self.frame, self.tile_cursor, self.pending = [], 0, 0, []

    # ------------------------------------------------------------------ detector
    def _run(self, it, x):
        it.set_tensor(it.get_input_details()[0]['index'], x[None])
        it.invoke()
        return [it.get_tensor(d['index'])[0] for d in it.get_output_details()]

    def detect_square(self, image, x0, y0, side):
        """Detections in the square [x0, x0 + side) x [y0, y0 + side) of the image (padded
        where it leaves the image): list of (box (4,), score, keypoints (4, 2)), pixels."""
        m = np.array([[DET_SIZE / side, 0, -x0 * DET_SIZE / side],
                      [0, DET_SIZE / side, -y0 * DET_SIZE / side]])
        crop = cv2.warpAffine(image, m, (DET_SIZE, DET_SIZE), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT)
        raw, logits = self._run(self.det, crop.astype(np.float32) / 127.5 - 1.0)
        self.calls['detector'] += 1
        scores = 1 / (1 + np.exp(-np.clip(logits[:, 0].astype(np.float64), -100, 100)))
        keep = np.flatnonzero(scores >= self.min_score)
        out = []
        for i in keep:
            r = raw[i] / DET_SIZE
            centre = r[:2] + self.anchors[i]
            half = r[2:4] / 2
            box = np.r_[centre - half, centre + half] * side + [x0, y0, x0, y0]
            kps = (r[4:12].reshape(4, 2) + self.anchors[i]) * side + [x0, y0]
            out.append((box, float(scores[i]), kps))
        return out

    def tiles(self, size):
        """Tile sets of an image (W, H): [whole frame], [short-side squares], [half-size
        squares], each overlapping by a third."""
        w, h = size
        sets = [[(-(max(w, h) - w) / 2, -(max(w, h) - h) / 2, max(w, h))]]
        for side in (min(w, h), min(w, h) / 2):
            if side >= max(w, h) or side < DET_SIZE / 2:
                continue
            nx = max(1, int(np.ceil((w - side) / (side * 2 / 3))) + 1)
            ny = max(1, int(np.ceil((h - side) / (side * 2 / 3))) + 1)
            xs = np.linspace(0, w - side, nx) if nx > 1 else [0.0]
            ys = np.linspace(0, h - side, ny) if ny > 1 else [0.0]
            sets.append([(float(x), float(y), float(side)) for y in ys for x in xs])
        return sets

    def search(self, image, tile_sets=None):
        """Detections over tile sets (all of them by default) merged by weighted NMS:
        list of (box, score, keypoints (4, 2))."""
        h, w = image.shape[:2]
        sets = self.tiles((w, h)) if tile_sets is None else tile_sets
        found = [d for tiles in sets for t in tiles for d in self.detect_square(image, *t)]
        if not found:
            return []
        boxes = np.array([d[0] for d in found])
        scores = np.array([d[1] for d in found])
        kps = np.array([d[2].ravel() for d in found])
        return [(b, s, k.reshape(4, 2)) for b, s, k in weighted_nms(boxes, scores, kps)]

    # ------------------------------------------------------------------ landmarks
    def landmarks(self, image, roi):
        """(33, 3) landmarks in image pixels (x, y, visibility), presence, and the next
        frame's region (from the alignment landmarks 33, 34)."""
        a = roi.crop_to_image(LM_SIZE)
        inv = cv2.invertAffineTransform(a)
        crop = cv2.warpAffine(image, inv, (LM_SIZE, LM_SIZE), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT)
        out = self._run(self.lm, crop.astype(np.float32) / 255.0)
        self.calls['landmarks'] += 1
        raw, flag = out[0].reshape(39, 5), float(out[1].ravel()[0])
        pts = raw[:, :2] @ a[:, :2].T + a[:, 2]
        vis = 1 / (1 + np.exp(-np.clip(raw[:, 3].astype(np.float64), -50, 50)))
        kp = np.c_[pts[:33], vis[:33]]
        h, w = image.shape[:2]
        outside = (kp[:, 0] < 0) | (kp[:, 1] < 0) | (kp[:, 0] >= w) | (kp[:, 1] >= h)
        kp[outside, 2] = 0.0
        return kp, flag, Roi.from_alignment(pts[33], pts[34])

    # ------------------------------------------------------------------ one frame
    def _squares(self, size):
        """This frame's squares to search: every tile on the first frame; while someone is
        missing, the whole frame and the next tile set; with everyone tracked, one square
        of the periodic search (queued every ``redetect_every`` frames), or none."""
        sets = self.tiles(size)
        if self.frame == 0:
            return [sq for tiles in sets for sq in tiles]
        if len(self.tracks) < self.max_people:
            self.pending = []
            self.tile_cursor = (self.tile_cursor + 1) % len(sets)
            return sets[0] + (sets[self.tile_cursor] if self.tile_cursor else [])
        if self.redetect_every and self.frame % self.redetect_every == 0:
            self.tile_cursor = (self.tile_cursor + 1) % len(sets)
            self.pending = sets[0] + (sets[self.tile_cursor] if self.tile_cursor else [])
        return [self.pending.pop(0)] if self.pending else []

    def __call__(self, image) -> List[Person]:
        """The people in one frame (``image`` (H, W, 3) uint8 RGB), tracks updated."""
        image = np.ascontiguousarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f'an image is (H, W, 3) uint8 RGB, got {image.shape} '
                             f'{image.dtype}')
        h, w = image.shape[:2]
        rois = [(t, t.roi) for t in self.tracks]
        squares = self._squares((w, h))
        if squares:
            for _, _, kps in self.search(image, [squares]):
                roi = Roi.from_alignment(kps[0], kps[1])
                if any(roi.same_body(r) for _, r in rois):
                    continue  # someone tracked (or found) already
                rois.append((None, roi))
        people = []
        for track, roi in rois:
            kp, flag, nxt = self.landmarks(image, roi)
            if flag < self.min_presence:
                continue
            if track is None:
                track = Person(self.next_id, kp, flag, nxt, aligned=nxt)
                self.next_id += 1
            else:
                # Constant velocity of the region (centre, size, rotation): a spin or a flip
                # turns the body ~12 degrees a frame at 30 fps, and the crop keeps up.
                track.keypoints, track.presence = kp, flag
                track.roi = nxt.extrapolate(track.aligned) if track.aligned else nxt
                track.aligned = nxt
                track.age += 1
            track.body25 = to_body25(kp, 'blazepose33')
            people.append(track)
        self.tracks = _merge_duplicates(people)[:max(self.max_people, 1) * 2]
        self.frame += 1
        # Snapshots: the tracks change with the next frame, what was returned must not.
        return [dataclasses.replace(t) for t in self.tracks]


def _overlap_of_smaller(a, b):
    """Intersection of two [x0, y0, x1, y1] boxes over the smaller one's area."""
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    small = min((a[2] - a[0]) * (a[3] - a[1]), (b[2] - b[0]) * (b[3] - b[1]))
    return w * h / small if small > 0 else 0.0


def _merge_duplicates(people, threshold=0.5, inside=0.8):
    """Two tracks on one body: landmark boxes overlapping by IoU > ``threshold``, or the
    smaller box ``inside`` the larger (a second, partial track on part of a body: it once
    held the second slot for 6 frames while a small reflection went unsearched). The
    older track stays, and at equal age the larger."""
    kept: List[Person] = []
    def area(p):
        b = p.box()
        return (b[2] - b[0]) * (b[3] - b[1])
    for p in sorted(people, key=lambda p: (-p.age, -area(p), p.track_id)):
        if all(iou(p.box(), q.box()) <= threshold and
               _overlap_of_smaller(p.box(), q.box()) <= inside for q in kept):
            kept.append(p)
    return sorted(kept, key=lambda p: p.track_id)


def first_person(image, detector: Optional[BlazePose] = None):
    """BODY_25 (25, 3) of the most present person in one image, or None (a convenience)."""
    det = detector or BlazePose(max_people=1)
    people = det(image)
    return max(people, key=lambda p: p.presence).body25 if people else None

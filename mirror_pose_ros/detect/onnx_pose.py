"""User-supplied ONNX pose models (onnxruntime, CPU): one-stage multi-person detectors.

Two output conventions are decoded, told apart by the model's outputs:

* **YOLO-pose** (Ultralytics export): one output (1, 5 + 3K, N) (or (1, N, 5 + 3K)): box
  centre x, y, width, height, score, then K x (x, y, visibility), in input pixels;
  input (1, 3, S, S) RGB in [0, 1]; boxes need non-maximum suppression here.
* **RTMO** (MMPose export): outputs ``dets`` (1, N, 5) [x0, y0, x1, y1, score] and
  ``keypoints`` (1, N, K, 3) (x, y, score), input pixels, after the model's own NMS;
  input (1, 3, S, S) BGR in [0, 255].

K = 17 is COCO-17, K = 133 COCO-WholeBody (its feet fill BODY_25's toes and heels).
Frames are letterboxed (aspect kept, padded with grey 114) to the model's input size and
the keypoints mapped back to the image. No tracking: detections carry no track id (the
pairing associates them, :class:`~mirror_pose_ros.detect.pairing.Associator`).
"""

from dataclasses import dataclass
from typing import List, Optional

import cv2
import numpy as np

from mirror_pose_ros.detect.blazepose import iou
from mirror_pose_ros.detect.layouts import to_body25

LAYOUT_BY_K = {17: 'coco17', 133: 'coco_wholebody'}


@dataclass
class Detection:
    """One person: BODY_25 (25, 3), the model's own keypoints (K, 3), box, score."""

    body25: np.ndarray
    keypoints: np.ndarray
    box: np.ndarray
    score: float
    track_id: Optional[int] = None


def nms(boxes, scores, threshold=0.45):
    """Indices kept by greedy non-maximum suppression ([x0, y0, x1, y1] boxes)."""
    keep = []
    for i in np.argsort(-scores):
        if all(iou(boxes[i], boxes[j]) <= threshold for j in keep):
            keep.append(int(i))
    return keep


def letterbox(image, size):
    """Letterbox (H, W, 3) into (size, size, 3), aspect kept; returns it and (scale, pad x,
    pad y): input = image * scale + pad."""
    h, w = image.shape[:2]
    s = min(size / w, size / h)
    nw, nh = int(round(w * s)), int(round(h * s))
    px, py = (size - nw) // 2, (size - nh) // 2
    out = np.full((size, size, 3), 114, np.uint8)
    out[py:py + nh, px:px + nw] = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR)
    return out, s, px, py


class OnnxPose:
    """``__call__(image)`` (H, W, 3) uint8 RGB -> list of :class:`Detection`."""

    name = 'onnx'

    def __init__(self, path, min_score=0.4, threads=1):
        import onnxruntime as ort
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(path), opts,
                                                providers=['CPUExecutionProvider'])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise RuntimeError(f'{path}: not a loadable ONNX model '
                               f'({str(exc).splitlines()[0][:200]})') from None
        inp = self.session.get_inputs()[0]
        shape = inp.shape
        if len(shape) != 4 or shape[1] != 3:
            raise RuntimeError(f'{path}: expected an image input (1, 3, H, W), got {shape}')
        self.input_name = inp.name
        self.size = int(shape[2]) if isinstance(shape[2], int) else 640
        outs = self.session.get_outputs()
        names = [o.name for o in outs]
        if 'dets' in names and 'keypoints' in names:
            self.kind = 'rtmo'
        elif len(outs) == 1:
            self.kind = 'yolo'
        else:
            raise RuntimeError(f'{path}: unknown pose model outputs {names} (YOLO-pose: one '
                               'output; RTMO: dets and keypoints)')
        self.min_score = min_score
        self.path = str(path)

    def _prepare(self, image):
        boxed, s, px, py = letterbox(image, self.size)
        if self.kind == 'rtmo':
            x = boxed[..., ::-1].astype(np.float32)  # BGR, 0-255
        else:
            x = boxed.astype(np.float32) / 255.0
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None]), s, px, py

    def __call__(self, image) -> List[Detection]:
        """The people in one frame."""
        x, s, px, py = self._prepare(image)
        outs = self.session.run(None, {self.input_name: x})
        if self.kind == 'rtmo':
            names = [o.name for o in self.session.get_outputs()]
            dets = outs[names.index('dets')][0]
            kps = outs[names.index('keypoints')][0]
            boxes, scores = dets[:, :4].astype(np.float64), dets[:, 4].astype(np.float64)
            keep = [i for i in range(len(scores)) if scores[i] >= self.min_score]
        else:
            out = outs[0][0]
            channels = {5 + 3 * k for k in LAYOUT_BY_K}
            if out.shape[0] not in channels and out.shape[1] in channels:
                out = out.T  # (N, C) exports
            out = out.astype(np.float64)
            if out.shape[0] not in channels:
                raise RuntimeError(f'{self.path}: YOLO-pose output {tuple(outs[0].shape)} has '
                                   'no axis of 5 + 3K values (K = 17 or 133)')
            k = (out.shape[0] - 5) // 3
            cx, cy, w, h, scores = out[:5]
            boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)
            kps = out[5:].T.reshape(-1, k, 3)
            cand = np.flatnonzero(scores >= self.min_score)
            keep = [int(cand[i]) for i in nms(boxes[cand], scores[cand])] if len(cand) else []
        k = kps.shape[1]
        if k not in LAYOUT_BY_K:
            raise RuntimeError(f'{self.path}: {k} keypoints per person; known layouts: 17 '
                               '(COCO-17), 133 (COCO-WholeBody)')
        people = []
        for i in keep:
            kp = np.array(kps[i], dtype=np.float64)
            kp[:, 0] = (kp[:, 0] - px) / s
            kp[:, 1] = (kp[:, 1] - py) / s
            box = (boxes[i] - [px, py, px, py]) / s
            people.append(Detection(to_body25(kp, LAYOUT_BY_K[k]), kp, box, float(scores[i])))
        return people

    def reset(self):
        """No state between frames."""

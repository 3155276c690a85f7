"""Detection room: images -> every person's BODY_25 keypoints, then person and reflection.

* :mod:`.blazepose`: the default backend (BlazePose weights from the mediapipe wheel, LiteRT
  interpreter), several people, tracked;
* :mod:`.onnx_pose`: user-supplied ONNX models (YOLO-pose, RTMO; COCO-17 / WholeBody);
* :mod:`.layouts`: detector layouts -> BODY_25;
* :mod:`.pairing`: roles over time from tracks and votes (no IDs needed);
* :mod:`.source`: frames from a video or an image folder;
* :mod:`.run`: a clip to EasyMocap annotation JSONs.
"""

BACKENDS = ('blazepose', 'onnx')


def make_detector(backend='blazepose', onnx_model=None, max_people=2, threads=1):
    """A detector: ``detector(rgb)`` -> people with ``body25`` (25, 3) and ``track_id``.

    Raises:
        ValueError: an unknown backend, or onnx without a model file.
        RuntimeError / FileNotFoundError: weights that cannot be loaded (one line).
    """
    if backend == 'blazepose':
        from mirror_pose_ros.detect.blazepose import BlazePose
        return BlazePose(max_people=max_people, threads=threads)
    if backend == 'onnx':
        if not onnx_model:
            raise ValueError('the onnx backend needs a model file (--onnx-model PATH, or the '
                             'node\'s onnx_model:=PATH)')
        from mirror_pose_ros.detect.onnx_pose import OnnxPose
        return OnnxPose(onnx_model, threads=threads)
    raise ValueError(f'unknown detector backend {backend!r}; known: {", ".join(BACKENDS)}')

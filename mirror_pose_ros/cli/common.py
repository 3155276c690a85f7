"""Flags and helpers shared by the subcommands."""

import json


def add_model_arg(parser):
    """--model: the body model file (default: the embedded one)."""
    parser.add_argument('--model', metavar='PATH', default=None,
                        help='SMPL model file (.npz/.pkl) or folder with SMPL_NEUTRAL.*; '
                             'default: the embedded Anny-derived model '
                             '(or $MIRROR_POSE_MODEL)')


def add_camera_args(parser):
    """--focal, --K, --edges and --image-size: what is known of the camera and the mirror."""
    parser.add_argument('--focal', type=float, default=None, help='known focal length (px)')
    parser.add_argument('--K', metavar='FILE',
                        help='known intrinsics: JSON 3x3 (or {"K": 3x3})')
    parser.add_argument('--edges', metavar='FILE',
                        help='mirror-edge segments, YAML/JSON: parallel, perpendicular and '
                             'vertical lists of [[x, y], [x, y]] segments')
    parser.add_argument('--image-size', type=int, nargs=2, metavar=('W', 'H'), default=None,
                        help='image size when the annotations do not give it (OpenPose)')


def read_K(path):
    """K (3, 3) from a JSON file holding 3x3 numbers or {"K": 3x3}; ValueError otherwise."""
    import numpy as np

    with open(path) as fh:
        try:
            data = json.load(fh)
        except json.JSONDecodeError as exc:
            raise ValueError(f'{path}: malformed JSON ({exc.msg})') from None
    try:
        K = np.asarray(data['K'] if isinstance(data, dict) else data, dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f'{path}: K must be 3 x 3 numbers ({exc})') from None
    if K.shape != (3, 3):
        raise ValueError(f'{path}: K must be 3 x 3, got {K.shape}')
    return K

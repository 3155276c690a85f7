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
    parser.add_argument('--fov', type=float, default=None, metavar='DEG',
                        help='known horizontal field of view (degrees), instead of --focal '
                             '(a phone\'s main camera: about 65-75; wide-angle: 100-120)')
    parser.add_argument('--K', metavar='FILE',
                        help='known intrinsics: JSON 3x3 (or {"K": 3x3})')
    parser.add_argument('--edges', metavar='FILE',
                        help='mirror-edge segments, YAML/JSON: parallel, perpendicular and '
                             'vertical lists of [[x, y], [x, y]] segments')
    parser.add_argument('--image-size', type=int, nargs=2, metavar=('W', 'H'), default=None,
                        help='image size when the annotations do not give it (OpenPose)')


def check_focal_args(args):
    """Refuse a --focal or --fov that no camera has, or both at once, before any file is
    read (ValueError, one line)."""
    focal, fov = getattr(args, 'focal', None), getattr(args, 'fov', None)
    if focal is not None and fov is not None:
        raise ValueError('give --focal or --fov, not both')
    if focal is not None and not focal > 0:
        raise ValueError(f'--focal {focal:g}: a focal length is a positive number of pixels')
    if fov is not None and not 0 < fov < 180:
        raise ValueError(f'--fov {fov:g}: a field of view is between 0 and 180 degrees')


def given_focal(args, width):
    """The focal (px) that --focal or --fov give for an image ``width`` px wide, or None;
    ValueError for both at once or a field of view out of range."""
    if args.focal is not None and args.fov is not None:
        raise ValueError('give --focal or --fov, not both')
    if args.fov is not None:
        from mirror_pose_ros.geometry.intrinsics import focal_from_fov
        return focal_from_fov(args.fov, width)
    return args.focal


def focal_text(focal, width):
    """'1234 px (hfov 75.8 deg)'."""
    from mirror_pose_ros.geometry.intrinsics import fov_from_focal
    return f'{focal:.0f} px (hfov {fov_from_focal(focal, width):.1f} deg)'


def focal_uncertainty(info, width):
    """', 68% interval 1450-1700 px (hfov 66-59 deg)' of an auto estimate's info, with a
    warning when the cost was still falling at the last focal tried; '' without info."""
    if not info or not info.get('interval_px'):
        return ''
    from mirror_pose_ros.geometry.intrinsics import fov_from_focal
    lo, hi = info['interval_px']
    text = (f', 68% interval {lo:.0f}-{hi:.0f} px (hfov {fov_from_focal(lo, width):.0f}-'
            f'{fov_from_focal(hi, width):.0f} deg) over {info["frames"]} frames')
    if info.get('at_edge'):
        text += ('; NOT DETERMINED: the cost still falls at the last focal tried; pass '
                 '--fov or --focal, or mirror edges')
    return text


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

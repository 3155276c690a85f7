"""``mirror-pose``: the command line of mirror_pose_ros.

Thin: parses arguments, calls the ROS-free core (or the ROS layer), prints.
"""

import argparse
import json
import logging
import sys
import time

from mirror_pose_ros.ros.env import apply_ros_safety

LOG = logging.getLogger('mirror_pose_ros')


def _add_model_arg(parser):
    parser.add_argument('--model', metavar='PATH', default=None,
                        help='SMPL model file (.npz/.pkl) or folder with SMPL_NEUTRAL.*; '
                             'default: the embedded Anny-derived model '
                             '(or $MIRROR_POSE_MODEL)')


def cmd_model_info(args):
    import torch

    from mirror_pose_ros.body import keypoints as kpfmt
    from mirror_pose_ros.body.io import load_body_model

    t0 = time.perf_counter()
    model = load_body_model(args.model)
    load_s = time.perf_counter() - t0
    with torch.no_grad():
        out = model(return_vertices=True)
    v = out.vertices[0]
    info = {
        'name': model.name,
        'file': model.source,
        'vertices': model.num_vertices,
        'faces': int(model.faces.shape[0]),
        'joints': int(out.joints.shape[1]),
        'betas': model.num_betas,
        'pose_correctives': model.posedirs is not None,
        'keypoint_formats': {fmt: n for fmt, n in model.keypoint_formats.items()},
        'stature_m_betas0': round(float(v[:, 1].max() - v[:, 1].min()), 4),
        'load_s': round(load_s, 4),
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f'model:      {info["name"]}')
    print(f'file:       {info["file"]}')
    print(f'vertices:   {info["vertices"]}   faces: {info["faces"]}')
    print(f'joints:     {info["joints"]} (SMPL kinematic tree)   betas: {info["betas"]}')
    print(f'pose correctives: {"yes" if info["pose_correctives"] else "none (zero)"}')
    for fmt, n in info['keypoint_formats'].items():
        print(f'keypoints:  {fmt} ({n}): {", ".join(kpfmt.FORMATS[fmt][:6])}, ...')
    print(f'stature at betas=0: {info["stature_m_betas0"]:.3f} m   loaded in '
          f'{1000 * load_s:.0f} ms')
    return 0


def build_parser():
    parser = argparse.ArgumentParser(
        prog='mirror-pose',
        description='3D human pose from a person and their mirror reflection '
                    '(Fang et al., CVPR 2021), offline and on ROS 2.')
    parser.add_argument('-v', '--verbose', action='store_true', help='debug logging')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True

    p = sub.add_parser('model-info', help='print the body model that would be used',
                       description='Load the body model and print its name, file, vertex '
                                   'and joint counts and keypoint formats.')
    _add_model_arg(p)
    p.add_argument('--json', action='store_true', help='print JSON instead of text')
    p.set_defaults(func=cmd_model_info)
    return parser


def main(argv=None):
    apply_ros_safety()
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format='%(levelname)s %(name)s: %(message)s')
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:
        print(f'mirror-pose {args.command}: error: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())

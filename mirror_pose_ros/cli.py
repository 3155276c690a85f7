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


def cmd_bench(args):
    import json as _json

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.eval.bench import BenchConfig, format_table, run_bench

    model = load_body_model(args.model)
    if args.quick:
        config = BenchConfig.quick(args.seed)
    else:
        config = BenchConfig(seed=args.seed)
    for key in ('sequences', 'frames', 'noise', 'normal', 'threads'):
        value = getattr(args, key)
        if value is not None:
            setattr(config, key, value)
    if args.methods:
        config.methods = tuple(m.strip() for m in args.methods.split(','))
    total = len(config.methods) * config.sequences
    done = [0]
    t0 = time.perf_counter()

    def progress(row, scene):
        done[0] += 1
        elapsed = time.perf_counter() - t0
        eta = elapsed / done[0] * (total - done[0])
        print(f'\r[{done[0]}/{total}] {row:<20} {scene.name} {scene.motion:<13} '
              f'elapsed {elapsed:5.0f} s, eta {eta:5.0f} s', end='', file=sys.stderr, flush=True)

    print(f'bench: seed {config.seed}, {config.sequences} sequences x {config.frames} frames, '
          f'noise x{config.noise}, normal prior: {config.normal}; rows: '
          f'{", ".join(config.methods)}', flush=True)
    report = run_bench(model, config, progress=progress)
    print(file=sys.stderr)
    print(format_table(report))
    if report['normal_prior_err_deg'] is not None:
        print(f'normal prior ({config.normal}) error: {report["normal_prior_err_deg"]:.2f} deg')
    if args.json:
        with open(args.json, 'w') as fh:
            _json.dump(report, fh, indent=2)
        print(f'wrote {args.json}')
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

    p = sub.add_parser('bench', help='accuracy of every formulation on synthetic scenes',
                       description='Generate synthetic gym-mirror sequences with ground truth, '
                                   'fit them with every formulation (single, paper-nosym, '
                                   'paper-nonormal, paper, reflect per frame, reflect sequence, '
                                   'reflect sequence with the true stature) and print the '
                                   'ablation table (MPJPE, PA-MPJPE, MRPE, scale-aligned MRPE '
                                   'in mm; normal error in degrees; ms per frame).')
    _add_model_arg(p)
    p.add_argument('--seed', type=int, default=0, help='scene generator seed (default 0)')
    p.add_argument('--sequences', type=int, default=None, help='sequences (default 4)')
    p.add_argument('--frames', type=int, default=None, help='frames per sequence (default 30)')
    p.add_argument('--noise', type=float, default=None,
                   help='keypoint noise as a multiple of the default 5 px at 1080p')
    p.add_argument('--normal', choices=['gt', 'vp', 'none'], default=None,
                   help='mirror normal prior: ground truth, vanishing point (default) or none')
    p.add_argument('--methods', default=None, help='comma-separated subset of the rows')
    p.add_argument('--threads', type=int, default=None, help='torch threads')
    p.add_argument('--quick', action='store_true',
                   help='a small configuration (2 sequences x 8 frames) for tests')
    p.add_argument('--json', metavar='PATH', help='also write the numbers as JSON')
    p.set_defaults(func=cmd_bench)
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

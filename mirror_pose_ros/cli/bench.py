"""`mirror-pose bench`: every formulation on synthetic scenes with ground truth."""

import sys
import time

from mirror_pose_ros.cli.common import add_model_arg

NAME = 'bench'
PARSER = dict(help='accuracy of every formulation on synthetic scenes',
              description='Generate synthetic gym-mirror sequences with ground truth, '
                          'fit them with every formulation (single, paper-nosym, '
                          'paper-nonormal, paper, reflect per frame, reflect sequence, '
                          'reflect sequence with the true stature) and print the '
                          'ablation table (MPJPE, PA-MPJPE, MRPE, scale-aligned MRPE '
                          'in mm; normal error in degrees; ms per frame).')


def add_arguments(p):
    """The subcommand's flags."""
    add_model_arg(p)
    p.add_argument('--seed', type=int, default=0, help='scene generator seed (default 0)')
    p.add_argument('--sequences', type=int, default=None, help='sequences (default 4)')
    p.add_argument('--frames', type=int, default=None, help='frames per sequence (default 30)')
    p.add_argument('--noise', type=float, default=None,
                   help='keypoint noise as a multiple of the default 5 px at 1080p')
    p.add_argument('--normal', choices=['gt', 'vp', 'none'], default=None,
                   help='mirror normal prior: ground truth, vanishing point (default) or none')
    p.add_argument('--methods', default=None, help='comma-separated subset of the rows')
    p.add_argument('--threads', type=int, default=None,
                   help='torch threads (default 1: fastest for per-frame fitting)')
    p.add_argument('--quick', action='store_true',
                   help='a small configuration (2 sequences x 8 frames) for tests')
    p.add_argument('--json', metavar='PATH', help='also write the numbers as JSON')
    p.add_argument('--focal-sweep', metavar='PNG', default=None,
                   help='instead: reflect-seq accuracy with the focal length scaled 0.7-1.3x, '
                        'a table and a plot written to PNG')
    p.add_argument('--no-auto-focal', action='store_true',
                   help='skip the annotation-free focal estimate in the calibration table')


def run(args):
    """Run the subcommand; returns its exit code."""
    import json as _json

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.eval.bench import BenchConfig, format_calibration, \
        format_focal_sweep, format_table, plot_focal_sweep, run_bench, run_focal_sweep
    from mirror_pose_ros.synth.scene import make_scenes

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
    if args.no_auto_focal:
        config.auto_focal = False
    if args.focal_sweep:
        scenes = make_scenes(model, config.seed, sequences=config.sequences,
                             frames=config.frames, noise_scale=config.noise)
        rows = run_focal_sweep(model, scenes, normal=config.normal)
        print(format_focal_sweep(rows))
        png = args.focal_sweep
        plot_focal_sweep(rows, png)
        print(f'wrote {png}')
        if args.json:
            with open(args.json, 'w') as fh:
                _json.dump({'config': {'seed': config.seed, 'sequences': config.sequences,
                                       'frames': config.frames, 'noise': config.noise},
                            'focal_sweep': rows}, fh, indent=2)
            print(f'wrote {args.json}')
        return 0
    report = run_bench(model, config, progress=progress)
    print(file=sys.stderr)
    print(format_table(report))
    print(format_calibration(report['calibration']))
    if report['normal_prior_err_deg'] is not None:
        print(f'normal prior ({config.normal}) error: {report["normal_prior_err_deg"]:.2f} deg')
    if args.json:
        with open(args.json, 'w') as fh:
            _json.dump(report, fh, indent=2)
        print(f'wrote {args.json}')
    return 0

"""`mirror-pose demo`: the live ROS 2 pipeline end to end on a synthetic clip."""

import json
import sys
import time

NAME = 'demo'
PARSER = dict(help='the live ROS 2 pipeline on a synthetic clip',
              description='Write a synthetic clip (or take --annots), run ingestion, '
                          'calibration, fitting and the MCAP recorder as separate '
                          'processes over DDS on loopback at 30 fps, then print '
                          'accuracy, output rate, latency and the MCAP path.')


def add_arguments(p):
    """The subcommand's flags."""
    p.add_argument('--annots', default=None, help='annotation folder instead of a synthetic '
                   'clip')
    p.add_argument('--out', default=None, help='output folder (default: a temp folder)')
    p.add_argument('--seed', type=int, default=0, help='synthetic clip seed')
    p.add_argument('--frames', type=int, default=300,
                   help='frames of the synthetic clip (default 300: 10 s at 30 fps)')
    p.add_argument('--rate', type=float, default=30.0, help='frames per second streamed')
    p.add_argument('--no-offline', action='store_true', help='skip the offline reference '
                   '(the same synthetic clip fitted as the bench\'s reflect-seq, ~4 s)')
    p.add_argument('--no-refit', action='store_true', help='skip refitting the capture '
                   'offline (mirror-pose fit capture.mcap on the recorded observations and '
                   'camera, scored against the synthetic clip\'s ground truth, ~6 s)')
    p.add_argument('--pixels', action='store_true', help='render the clip and stream it as '
                   'a camera (video_publisher, JPEG) through keypoint_detector: pixels end '
                   'to end (use --rate 10 on 2 cores; the render takes ~0.2 s a frame)')
    p.add_argument('--people', type=int, default=1, help='N > 1 (up to 6): a crowd of N people '
                   'before the mirror, ID-less detections on keypoints, every person paired '
                   'and fitted (humans/bodies/<id>/... topics); per-body figures')
    p.add_argument('--smooth-lag', type=int, choices=(0, 1), default=0,
                   help='1: the fitting node sends each fit a frame late, refitted between '
                   'its two neighbours (node parameter smooth_lag)')
    p.add_argument('--json', metavar='PATH', help='write the figures as JSON')


def run(args):
    """Run the subcommand; returns its exit code."""
    from mirror_pose_ros.ros.demo import format_report, run_demo

    t0 = time.perf_counter()
    if args.people < 1 or args.people > 6:
        print('mirror-pose demo: error: --people must be 1 to 6', file=sys.stderr)
        return 2
    if args.people > 1:
        from mirror_pose_ros.ros.demo_crowd import format_crowd, run_crowd_demo
        if args.annots or args.pixels:
            print('mirror-pose demo: error: --people takes neither --annots nor --pixels',
                  file=sys.stderr)
            return 2
        report = run_crowd_demo(args.out, args.people, seed=args.seed, frames=args.frames,
                                rate=args.rate, log=lambda m: print(m, flush=True),
                                smooth_lag=args.smooth_lag)
        print(format_crowd(report))
        print(f'demo finished in {time.perf_counter() - t0:.0f} s')
        if args.json:
            with open(args.json, 'w') as fh:
                json.dump(report, fh, indent=2)
        return 0 if report['frames_out'] else 1
    report = run_demo(args.out, args.annots, seed=args.seed, frames=args.frames,
                      rate=args.rate, log=lambda m: print(m, flush=True),
                      offline=not args.no_offline, refit=not args.no_refit,
                      pixels=args.pixels, smooth_lag=args.smooth_lag)
    print(format_report(report))
    print(f'demo finished in {time.perf_counter() - t0:.0f} s')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(report, fh, indent=2)
        print(f'wrote {args.json}')
    return 0 if report['frames_out'] else 1

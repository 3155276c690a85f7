"""`mirror-pose fit`: SMPL bodies for every frame of an annotation folder or a capture."""

import sys
from pathlib import Path

from mirror_pose_ros.cli.common import add_camera_args, add_model_arg, read_K

NAME = 'fit'
PARSER = dict(help='fit a folder of annotation JSONs (EasyMocap/OpenPose) '
              'or a live capture (.mcap)',
              description='Fit SMPL bodies to the person and the reflection in every '
                          'frame of a folder of EasyMocap- or OpenPose-layout JSONs, '
                          'or of a capture recorded by mcap_recorder (its /observation '
                          'messages and last /camera_info, written out as annots/ '
                          'first: the offline sequence fit of a live stream). '
                          'Writes smpl/NNNNNN.json (EasyMocap layout, id 0 real, 1 '
                          'reflection), keypoints3d/NNNNNN.json (BODY_25, camera '
                          'frame, metres), camera.json, mirror.json and summary.json.')


def add_arguments(p):
    """The subcommand's flags."""
    add_model_arg(p)
    p.add_argument('input', help='folder of annotation JSONs (or holding annots/), or a '
                   'capture .mcap')
    p.add_argument('--out', required=True, help='output folder')
    p.add_argument('--mode', choices=['reflect', 'paper', 'single'], default='reflect',
                   help='formulation (default reflect)')
    p.add_argument('--frames-independent', action='store_true',
                   help='fit every frame on its own (unrelated images)')
    p.add_argument('--forward-only', action='store_true',
                   help='sequences: skip the reverse pass (half the time; a wrong start of '
                   'the clip then carries forward for longer)')
    p.add_argument('--resume', action='store_true', help='continue an interrupted run')
    add_camera_args(p)
    p.add_argument('--height', type=float, default=None,
                   help="the subject's stature in metres (fixes the metric scale)")
    p.add_argument('--no-auto-focal', action='store_true',
                   help='never run the annotation-free focal estimate (use a default focal)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.add_argument('--threads', type=int, default=1,
                   help='torch threads (default 1: fastest for per-frame fitting)')


def run(args):
    """Run the subcommand; returns its exit code."""
    import torch

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.geometry.calibration import read_edges_file
    from mirror_pose_ros.offline import fit_folder, FitOptions

    torch.set_num_threads(args.threads)
    source = args.input
    if str(args.input).endswith('.mcap'):
        from mirror_pose_ros.io.capture import capture_to_annotations
        try:
            cap = capture_to_annotations(args.input, Path(args.out) / 'annots',
                                         image_size=args.image_size)
        except (OSError, ValueError) as exc:
            print(f'mirror-pose fit: error: {exc}', file=sys.stderr)
            return 2
        source = cap['folder']
        focal = 'no camera_info' if cap['K'] is None else f'focal {cap["K"][0, 0]:.1f} px ' \
            'from its last camera_info'
        cut = ' (the file was not closed: read to its last complete chunk)' \
            if cap['truncated'] else ''
        print(f'capture {args.input}: {len(cap["stamps"])} observations '
              f'({len(cap["skipped"])} skipped){cut}, {focal} -> {source}', file=sys.stderr)
    model = load_body_model(args.model)
    opts = FitOptions(mode=args.mode, independent=args.frames_independent, resume=args.resume,
                      focal=args.focal, K=read_K(args.K) if args.K else None,
                      edges=read_edges_file(args.edges) if args.edges else None,
                      height=args.height, auto_focal=not args.no_auto_focal,
                      image_size=tuple(args.image_size) if args.image_size else None,
                      forward_only=args.forward_only)
    try:
        summary = fit_folder(source, args.out, model, opts, progress=not args.quiet)
    except KeyboardInterrupt:
        print(f'interrupted: the frames done so far are in {args.out}; rerun with --resume',
              file=sys.stderr)
        return 130

    def num(x, fmt='{:.1f}', unit=''):
        return 'n/a' if x is None else fmt.format(x) + unit
    print(f'fitted {summary["frames_fitted"]} of {summary["frames_total"]} frames '
          f'({summary["frames_skipped"]} skipped), {num(summary["fps"])} frames/s; median '
          f'reprojection {num(summary["reproj_px_median_real"], "{:.2f}", " px")} (real), '
          f'{num(summary["reproj_px_median_mirror"], "{:.2f}", " px")} (mirror); focal '
          f'{num(summary["focal_px"], "{:.0f}", " px")} '
          f'({summary["focal_source"]}); wrote {args.out}')
    for s in summary['skipped'][:10]:
        print(f'  skipped {s["frame"]}: {s["reason"]}')
    return 0 if summary['frames_fitted'] else 1

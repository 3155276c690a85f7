"""`mirror-pose fit`: SMPL bodies for every frame of an annotation folder or a capture."""

import sys
import time
from pathlib import Path

from mirror_pose_ros.cli.common import add_camera_args, add_model_arg, check_focal_args, \
    focal_text, focal_uncertainty, read_K

NAME = 'fit'
PARSER = dict(help='fit a video, an image folder, a folder of annotation JSONs '
              '(EasyMocap/OpenPose) or a live capture (.mcap)',
              description='Fit SMPL bodies to the person and the reflection in every '
                          'frame of a video or image folder (detected first, as mirror-pose '
                          'detect does, into OUT/annots), of a folder of EasyMocap- or '
                          'OpenPose-layout JSONs, or of a capture recorded by mcap_recorder '
                          '(its /observation messages and last /camera_info, written out '
                          'as annots/ first: the offline sequence fit of a live stream). '
                          'Writes smpl/NNNNNN.json (EasyMocap layout, id 0 real, 1 '
                          'reflection), keypoints3d/NNNNNN.json (BODY_25, camera '
                          'frame, metres), camera.json, mirror.json and summary.json.')


def add_arguments(p):
    """The subcommand's flags."""
    add_model_arg(p)
    p.add_argument('input', help='video, folder of images, folder of annotation JSONs (or '
                   'holding annots/), or a capture .mcap')
    p.add_argument('--out', required=True, help='output folder')
    p.add_argument('--mode', choices=['reflect', 'paper', 'single'], default='reflect',
                   help='formulation (default reflect)')
    p.add_argument('--frames-independent', action='store_true',
                   help='fit every frame on its own (unrelated images)')
    p.add_argument('--forward-only', action='store_true',
                   help='sequences: skip the reverse pass (half the time; a wrong start of '
                   'the clip then carries forward for longer)')
    p.add_argument('--no-smooth', action='store_true',
                   help='sequences: keep the passes\' fits, not smoothed between neighbouring '
                   'frames (config sequence_smooth; smoothing costs ~4 ms a frame)')
    p.add_argument('--resume', action='store_true', help='continue an interrupted run')
    add_camera_args(p)
    p.add_argument('--height', type=float, default=None,
                   help="the subject's stature in metres (fixes the metric scale)")
    p.add_argument('--scene-image', metavar='PNG', default=None,
                   help='an image of the scene: its floor seams and wall edges give the focal '
                   '(videos: a frame of their own, unless --focal/--fov/--K)')
    p.add_argument('--no-auto-focal', action='store_true',
                   help='never run the annotation-free focal estimate (use a default focal)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.add_argument('--threads', type=int, default=1,
                   help='torch threads (default 1: fastest for per-frame fitting)')
    p.add_argument('--workers', type=int, default=1, choices=(1, 2),
                   help='2: fit the reverse pass in a second process, on another core (the '
                   'same results; default 1)')
    from mirror_pose_ros.cli.detect import add_detector_args
    g = p.add_argument_group('video and image input (the detector)')
    add_detector_args(g)
    g.add_argument('--fps', type=float, default=None, help='frame rate of an image folder')
    g.add_argument('--limit', type=int, default=None, help='only the first N frames')


def run(args):
    """Run the subcommand; returns its exit code. An --out folder this run made is removed
    again when the run fails on its input before writing any file into it."""
    created = not Path(args.out).exists()
    try:
        code = _run(args)
    except BaseException:
        if created:
            _remove_if_empty(Path(args.out))
        raise
    if code == 2 and created:
        _remove_if_empty(Path(args.out))
    return code


def _remove_if_empty(folder):
    """Remove ``folder`` and its subfolders if no file is in any of them."""
    if folder.is_dir() and not any(p.is_file() for p in folder.rglob('*')):
        for sub in sorted(folder.rglob('*'), key=lambda p: len(p.parts), reverse=True):
            sub.rmdir()
        folder.rmdir()


def _run(args):
    import torch

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.geometry.calibration import read_edges_file
    from mirror_pose_ros.offline import fit_folder, FitOptions

    from mirror_pose_ros.detect.source import is_image_folder, is_video

    try:
        check_focal_args(args)
    except ValueError as exc:
        print(f'mirror-pose fit: error: {exc}', file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    t_start = time.perf_counter()
    source = args.input
    size = tuple(args.image_size) if args.image_size else None
    scene, ignored = (args.scene_image, None), ()
    detected = is_video(args.input) or is_image_folder(args.input)
    if detected:
        from mirror_pose_ros.cli.detect import detect_to_folder
        from mirror_pose_ros.detect.run import format_summary
        try:
            det = detect_to_folder(args, args.out)
        except (RuntimeError, FileNotFoundError, ValueError) as exc:
            print(f'mirror-pose fit: error: {exc}', file=sys.stderr)
            return 2
        print(f'detected {args.input}: {format_summary(det)}', file=sys.stderr)
        source, size = str(Path(args.out) / 'annots'), tuple(det['image_size'])
        scene = (det['scene_image'], det['scene_frame'])
        from mirror_pose_ros.fitting.focal import IGNORED
        ignored = IGNORED  # a detector's face and feet mislead the auto focal
    elif str(args.input).endswith('.mcap'):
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
        more = f', {len(cap["slots"])} tracked pairs' if len(cap['slots']) > 1 else ''
        print(f'capture {args.input}: {len(cap["stamps"])} observations '
              f'({len(cap["skipped"])} skipped){more}{cut}, {focal} -> {source}',
              file=sys.stderr)
        if cap['repairs']:
            print(f'warning: capture repaired: {cap["repairs"].line()}', file=sys.stderr)
    model = load_body_model(args.model)
    opts = FitOptions(mode=args.mode, independent=args.frames_independent, resume=args.resume,
                      focal=args.focal, fov=args.fov, K=read_K(args.K) if args.K else None,
                      edges=read_edges_file(args.edges) if args.edges else None,
                      height=args.height, auto_focal=not args.no_auto_focal,
                      image_size=size, scene_image=scene[0], scene_frame=scene[1],
                      focal_ignored=ignored,
                      forward_only=args.forward_only, workers=args.workers,
                      smooth=not args.no_smooth)
    try:
        summary = fit_folder(source, args.out, model, opts, progress=not args.quiet)
    except KeyboardInterrupt:
        print(f'interrupted: the frames done so far are in {args.out}; rerun with --resume',
              file=sys.stderr)
        return 130

    def num(x, fmt='{:.1f}', unit=''):
        return 'n/a' if x is None else fmt.format(x) + unit
    width = (summary.get('image_size') or [0])[0]
    focal = 'n/a' if summary['focal_px'] is None or not width else \
        focal_text(summary['focal_px'], width)
    # (frames/s of the fitting; with a video, the whole run's too: detection included)
    whole = '' if not (detected and summary['frames_fitted']) else \
        f' ({summary["frames_fitted"] / (time.perf_counter() - t_start):.1f} with detection)'
    print(f'fitted {summary["frames_fitted"]} of {summary["frames_total"]} frames '
          f'({summary["frames_skipped"]} skipped), {num(summary["fps"])} frames/s fitting'
          f'{whole}; median '
          f'reprojection {num(summary["reproj_px_median_real"], "{:.2f}", " px")} (real), '
          f'{num(summary["reproj_px_median_mirror"], "{:.2f}", " px")} (mirror); focal '
          f'{focal} ({summary["focal_source"]}'
          f'{focal_uncertainty(summary.get("focal_info"), width)}'
          f'); wrote {args.out}')
    if not summary.get('bodies') and summary.get('stature_m'):
        print(f'stature {summary["stature_m"]:.2f} m (the fitted shape; the scale of one '
              'camera is this guess unless --height is given)')
    if summary.get('bodies'):
        statures = summary.get('scene_statures_m') or {}
        print('several people: ' + ', '.join(
            f'pair {k} (ids {2 * int(k)}, {2 * int(k) + 1}) {n} frames' +
            (f', {statures[k]:.2f} m' if k in statures else '')
            for k, n in summary['bodies'].items()) +
            ('; statures at one scale for the scene (one mirror)' if statures else ''))
    for s in summary['skipped'][:10]:
        print(f'  skipped {s["frame"]}: {s["reason"]}')
    return 0 if summary['frames_fitted'] or summary.get('bodies') else 1

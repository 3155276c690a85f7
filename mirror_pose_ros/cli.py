"""``mirror-pose``: the command line of mirror_pose_ros.

Thin: parses arguments, calls the ROS-free core (or the ROS layer), prints.
"""

import argparse
import json
import logging
import sys
import time
from pathlib import Path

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


def cmd_synth(args):
    import numpy as np

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.synth.scene import make_scene, NoiseConfig
    from mirror_pose_ros.synth.write import write_scene

    model = load_body_model(args.model)
    rng = np.random.default_rng(args.seed)
    scene = make_scene(model, rng, frames=args.frames, motion=args.motion,
                       noise=NoiseConfig().scaled(args.noise))
    annots = write_scene(scene, args.out, ids=not args.no_ids,
                         shuffle_rng=rng if args.no_ids else None)
    print(f'wrote {scene.frames} frames ({scene.motion}, stature {scene.stature:.2f} m, '
          f'focal {scene.K[0, 0]:.0f} px) to {annots}; ground truth in {args.out}/gt.npz')
    return 0


def cmd_calibrate(args):
    import json as _json

    import numpy as np

    from mirror_pose_ros.geometry.calibration import calibrate, read_edges_file
    from mirror_pose_ros.io.annotations import read_folder

    frames, errors = read_folder(args.annots)
    for e in errors:
        print(f'warning: skipped {e["file"]}: {e["reason"]}', file=sys.stderr)
    if not frames:
        print('mirror-pose calibrate: error: no readable annotation file', file=sys.stderr)
        return 2
    sizes = {fr.image_size for fr in frames if fr.image_size}
    if args.image_size:
        size = tuple(args.image_size)
    elif len(sizes) == 1:
        size = sizes.pop()
    else:
        print('mirror-pose calibrate: error: image size unknown or not the same in every '
              'file; pass --image-size W H', file=sys.stderr)
        return 2
    edges = read_edges_file(args.edges) if args.edges else None
    K = None
    if args.K:
        with open(args.K) as fh:
            K = np.asarray(_json.load(fh), dtype=np.float64).reshape(3, 3)

    def auto_focal(pairs, v0):
        from mirror_pose_ros.body.io import load_body_model
        from mirror_pose_ros.fitting.focal import focal_by_fit
        from mirror_pose_ros.types import Observation

        obs = [Observation(real=r, mirror=m, image_size=size, frame=name)
               for name, r, m in pairs]
        print('annotation-free focal: fitting the body at 7 focal lengths ...',
              file=sys.stderr, flush=True)
        f, _ = focal_by_fit(load_body_model(args.model), obs, v0, progress=lambda i, n: print(
            f'  {i}/{n}', file=sys.stderr, flush=True))
        return f

    cal = calibrate(frames, size, edges=edges, focal=args.focal, K=K,
                    free_principal_point=args.free_principal_point,
                    auto_focal=auto_focal if args.auto_focal else None)
    cal.errors = errors + cal.errors

    def fmt(v):
        return 'n/a' if v is None else np.array2string(np.asarray(v), precision=4,
                                                       suppress_small=True)
    print(f'frames: {len(frames)}  pairs: {len(cal.roles)}  correspondences: '
          f'{cal.correspondences}  inliers: {cal.inliers}')
    if cal.v0 is not None:
        finite = abs(cal.v0[2]) > 1e-9
        where = f'({cal.v0[0] / cal.v0[2]:.1f}, {cal.v0[1] / cal.v0[2]:.1f}) px' if finite \
            else 'at infinity'
        print(f'v0 (mirror normal): {fmt(cal.v0)} = {where}, sigma {cal.v0_sigma_deg:.3f} deg')
    print(f'v1 (parallel to mirror): {fmt(cal.v1)}')
    print(f'focal: {"n/a" if cal.focal_px is None else f"{cal.focal_px:.1f} px"} '
          f'({cal.focal_source or "not determined"})')
    print(f'K: {fmt(cal.K)}')
    print(f'normal: {fmt(cal.normal)}')
    for e in cal.errors:
        print(f'note: {e.get("stage", e.get("frame", ""))}: {e["reason"]}')
    if args.json:
        from mirror_pose_ros.io.annotations import atomic_write_json
        atomic_write_json(args.json, cal.to_json())
        print(f'wrote {args.json}')
    return 0 if cal.v0 is not None else 1


def _read_K(path):
    import json as _json

    import numpy as np

    with open(path) as fh:
        data = _json.load(fh)
    K = np.asarray(data['K'] if isinstance(data, dict) else data, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f'{path}: K must be 3 x 3, got {K.shape}')
    return K


def cmd_fit(args):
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
                      focal=args.focal, K=_read_K(args.K) if args.K else None,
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


def cmd_export_dataset(args):
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.export import export_dataset, format_export_table

    model = load_body_model(args.model)
    report = export_dataset(args.runs, args.out, model, min_quality=args.min_quality)
    print(format_export_table(report))
    print(f'wrote {args.out}: {report["frames_kept"]} frames')
    return 0 if report['frames_kept'] else 1


def cmd_render(args):
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.render.run import render_run

    model = load_body_model(args.model)
    count, missing = render_run(args.run, model, args.out, video=args.video, images=args.images,
                                skeleton=args.skeleton, side=args.side_view)
    note = f' ({missing} without a background image)' if missing else ''
    print(f'rendered {count} frames{note} to {args.out}')
    return 0


def cmd_pipeline(args):
    from mirror_pose_ros.ros.pipeline import main as pipeline_main

    return pipeline_main(args.rest, prog='mirror-pose pipeline')


def cmd_demo(args):
    from mirror_pose_ros.ros.demo import format_report, run_demo

    t0 = time.perf_counter()
    report = run_demo(args.out, args.annots, seed=args.seed, frames=args.frames,
                      rate=args.rate, log=lambda m: print(m, flush=True),
                      offline=not args.no_offline, refit=not args.no_refit)
    print(format_report(report))
    print(f'demo finished in {time.perf_counter() - t0:.0f} s')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(report, fh, indent=2)
        print(f'wrote {args.json}')
    return 0 if report['frames_out'] else 1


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
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser('synth', help='write a synthetic clip (EasyMocap layout + ground truth)',
                       description='Generate one synthetic gym-mirror clip and write it as '
                                   'EasyMocap annotation JSONs (annots/) with gt.npz.')
    _add_model_arg(p)
    p.add_argument('out', help='output folder')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--frames', type=int, default=60)
    p.add_argument('--motion', default=None, help='squat, lunge, jumping_jack, arm_raises, '
                   'torso_twist, bending or jump (default: random)')
    p.add_argument('--noise', type=float, default=1.0, help='keypoint noise multiple')
    p.add_argument('--no-ids', action='store_true',
                   help='write personID -1 and shuffle the two people (role assignment test)')
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser('calibrate', help='mirror normal and focal length from annotations',
                       description='Estimate v0 (the mirror normal\'s vanishing point) from '
                                   'person/reflection keypoint correspondences, v1 from '
                                   'mirror-edge segments (--edges or the files\' vanish_line), '
                                   'the focal length (or from the upright body direction when '
                                   'there are no lines), K and the mirror normal.')
    p.add_argument('annots', help='folder of EasyMocap or OpenPose annotation JSONs')
    p.add_argument('--edges', metavar='FILE', help='YAML/JSON: parallel, perpendicular and '
                   'vertical lists of [[x, y], [x, y]] segments')
    p.add_argument('--focal', type=float, default=None, help='known focal length (px)')
    p.add_argument('--K', metavar='FILE', help='known intrinsics: JSON 3x3')
    p.add_argument('--image-size', type=int, nargs=2, metavar=('W', 'H'), default=None)
    p.add_argument('--free-principal-point', action='store_true',
                   help='estimate the principal point from three vanishing points '
                        '(default: the image centre, more stable)')
    p.add_argument('--auto-focal', action='store_true',
                   help='with no edges and no --focal: estimate the focal length from the '
                        'keypoints alone by fitting the body (about 20 s)')
    _add_model_arg(p)
    p.add_argument('--json', metavar='PATH', help='write the result as JSON')
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser('demo', help='the live ROS 2 pipeline on a synthetic clip',
                       description='Write a synthetic clip (or take --annots), run ingestion, '
                                   'calibration, fitting and the MCAP recorder as separate '
                                   'processes over DDS on loopback at 30 fps, then print '
                                   'accuracy, output rate, latency and the MCAP path.')
    p.add_argument('--annots', default=None, help='annotation folder instead of a synthetic '
                   'clip')
    p.add_argument('--out', default=None, help='output folder (default: a temp folder)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--frames', type=int, default=300,
                   help='frames of the synthetic clip (default 300: 10 s at 30 fps)')
    p.add_argument('--rate', type=float, default=30.0, help='frames per second streamed')
    p.add_argument('--no-offline', action='store_true', help='skip the offline reference '
                   '(the same synthetic clip fitted as the bench\'s reflect-seq, ~4 s)')
    p.add_argument('--no-refit', action='store_true', help='skip refitting the capture '
                   'offline (mirror-pose fit capture.mcap on the recorded observations and '
                   'camera, scored against the synthetic clip\'s ground truth, ~6 s)')
    p.add_argument('--json', metavar='PATH', help='write the figures as JSON')
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser('pipeline', add_help=False,
                       help='ingestion, calibration and fitting (and a recorder) in one '
                            'process over ROS 2 (see `mirror-pose pipeline --help`)')
    p.add_argument('rest', nargs=argparse.REMAINDER)
    p.set_defaults(func=cmd_pipeline)

    p = sub.add_parser('fit', help='fit a folder of annotation JSONs (EasyMocap/OpenPose) '
                       'or a live capture (.mcap)',
                       description='Fit SMPL bodies to the person and the reflection in every '
                                   'frame of a folder of EasyMocap- or OpenPose-layout JSONs, '
                                   'or of a capture recorded by mcap_recorder (its /observation '
                                   'messages and last /camera_info, written out as annots/ '
                                   'first: the offline sequence fit of a live stream). '
                                   'Writes smpl/NNNNNN.json (EasyMocap layout, id 0 real, 1 '
                                   'reflection), keypoints3d/NNNNNN.json (BODY_25, camera '
                                   'frame, metres), camera.json, mirror.json and summary.json.')
    _add_model_arg(p)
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
    p.add_argument('--focal', type=float, default=None, help='known focal length (px)')
    p.add_argument('--K', metavar='FILE', help='known intrinsics: JSON 3x3 (or {"K": 3x3})')
    p.add_argument('--edges', metavar='FILE', help='mirror-edge segments (see calibrate)')
    p.add_argument('--height', type=float, default=None,
                   help="the subject's stature in metres (fixes the metric scale)")
    p.add_argument('--image-size', type=int, nargs=2, metavar=('W', 'H'), default=None,
                   help='image size when the annotations do not give it (OpenPose)')
    p.add_argument('--no-auto-focal', action='store_true',
                   help='never run the annotation-free focal estimate (use a default focal)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.add_argument('--threads', type=int, default=1,
                   help='torch threads (default 1: fastest for per-frame fitting)')
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser('export-dataset', help='collect fitted runs into one training file',
                       description='Collect fit output folders into one .npz (image path, '
                                   'SMPL parameters, 3D joints, 2D keypoints, K, quality per '
                                   'frame), dropping frames below --min-quality.')
    _add_model_arg(p)
    p.add_argument('runs', nargs='+', help='fit output folders')
    p.add_argument('--out', required=True, help='output .npz')
    p.add_argument('--min-quality', type=float, default=0.5,
                   help='keep frames with quality >= this (0..1, default 0.5)')
    p.set_defaults(func=cmd_export_dataset)

    p = sub.add_parser('render', help='draw a fitted run over its video or images',
                       description='Draw the fitted real body and reflection (shaded mesh, or '
                                   'skeleton) and the mirror outline over the frames; on a '
                                   'blank canvas when no video or images are given.')
    _add_model_arg(p)
    p.add_argument('run', help='fit output folder')
    p.add_argument('--video', default=None, help='the clip the annotations come from')
    p.add_argument('--images', default=None, help='folder of the annotated images')
    p.add_argument('--out', required=True, help='OUT.mp4 or a folder for PNGs')
    p.add_argument('--skeleton', action='store_true', help='skeletons instead of meshes')
    p.add_argument('--3d', dest='side_view', action='store_true',
                   help='add a top-down view of camera, bodies and mirror')
    p.set_defaults(func=cmd_render)
    return parser


def main(argv=None):
    apply_ros_safety()
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ['pipeline']:  # its own options, --help included (argparse would eat them)
        return cmd_pipeline(argparse.Namespace(rest=argv[1:]))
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

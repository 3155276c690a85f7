"""`mirror-pose batch`: many clips fitted on a distributed engine, resumable."""

from mirror_pose_ros.cli.common import add_model_arg

NAME = 'batch'
PARSER = dict(help='fit many clips (folders, videos, captures, manifests) on a local or remote '
                   'Dask cluster',
              description='Fit every clip as `mirror-pose fit` would, each into OUT/NAME/ '
                          '(written atomically), on a local cluster of --workers processes '
                          'bound to 127.0.0.1, or on an existing one (--address). Clips done '
                          'before with the same options are skipped; a failing clip is '
                          'retried --retries times, then reported, and the rest go on. '
                          'Writes OUT/batch_report.json and, while running, '
                          'OUT/batch_progress.json.')


def add_arguments(p):
    """The subcommand's flags."""
    p.add_argument('inputs', nargs='+', help='annotation folders, videos, captures (.mcap), or '
                   'manifests (.txt: a path a line; .json: a list)')
    p.add_argument('--out', required=True, help='output folder (one subfolder a clip)')
    p.add_argument('--workers', type=int, default=2, help='local worker processes '
                   '(default 2); ignored with --address')
    p.add_argument('--address', default=None, help='join a running scheduler, e.g. '
                   'tcp://10.0.0.5:8786 (see docs/batch.md)')
    p.add_argument('--retries', type=int, default=2,
                   help='attempts after the first for a failing clip (default 2)')
    p.add_argument('--threads', type=int, default=1, help='torch threads per worker')
    p.add_argument('--mode', choices=['reflect', 'paper', 'single'], default='reflect',
                   help='formulation, as fit --mode')
    p.add_argument('--forward-only', action='store_true', help='skip the reverse pass')
    p.add_argument('--frames-independent', action='store_true',
                   help='fit each frame on its own, as fit --frames-independent')
    p.add_argument('--no-smooth', action='store_true',
                   help='keep the passes\' fits, not smoothed (see fit --help)')
    p.add_argument('--focal', type=float, default=None, help='known focal length (px)')
    p.add_argument('--height', type=float, default=None, help='subject stature (m)')
    p.add_argument('--export', metavar='FILE.npz', default=None,
                   help='also collect the fitted clips into one training file')
    p.add_argument('--min-quality', type=float, default=0.5,
                   help='with --export: the frames kept (fit quality, 0-1)')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    add_model_arg(p)


def run(args):
    """Run the subcommand; returns its exit code."""
    from pathlib import Path

    from mirror_pose_ros.batch.run import run_batch

    if args.workers < 1:
        raise ValueError('--workers must be at least 1')
    options = {'mode': args.mode, 'forward_only': args.forward_only,
               'independent': args.frames_independent, 'focal': args.focal,
               'height': args.height, 'model': args.model, 'smooth': not args.no_smooth}
    report = run_batch(args.inputs, args.out, options, workers=args.workers,
                       address=args.address, retries=args.retries, threads=args.threads,
                       progress=not args.quiet)
    print(f'batch: {report["clips"]} clips: {report["done"]} fitted, {report["skipped"]} '
          f'already done, {report["failed"]} failed; {report["frames_fitted"]} frames in '
          f'{report["seconds"]:.1f} s ({report["fps"] or 0:.1f} frames/s); report '
          f'{Path(args.out) / "batch_report.json"}')
    for row in report['rows']:
        if row['status'] == 'failed':
            print(f'  failed {row["name"]}: {row["reason"]}')
    if args.export:
        from mirror_pose_ros.body.io import load_body_model
        from mirror_pose_ros.export import export_dataset, format_export_table
        runs = [Path(args.out) / r['name'] for r in report['rows']
                if r['status'] in ('done', 'skipped')]
        exported = export_dataset(runs, args.export, load_body_model(args.model),
                                  min_quality=args.min_quality)
        print(format_export_table(exported))
        print(f'wrote {args.export}: {exported["frames_kept"]} frames')
    return 0 if report['failed'] == 0 else 1

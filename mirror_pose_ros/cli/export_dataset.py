"""`mirror-pose export-dataset`: fitted runs collected into one training file."""

from mirror_pose_ros.cli.common import add_model_arg

NAME = 'export-dataset'
PARSER = dict(help='collect fitted runs into one training file',
              description='Collect fit output folders into one .npz (image path, '
                          'SMPL parameters, 3D joints, 2D keypoints, K, quality per '
                          'frame), dropping frames below --min-quality.')


def add_arguments(p):
    """The subcommand's flags."""
    add_model_arg(p)
    p.add_argument('runs', nargs='+', help='fit output folders')
    p.add_argument('--out', required=True, help='output .npz')
    p.add_argument('--min-quality', type=float, default=0.5,
                   help='keep frames with quality >= this (0..1, default 0.5)')


def run(args):
    """Run the subcommand; returns its exit code."""
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.export import export_dataset, format_export_table

    model = load_body_model(args.model)
    report = export_dataset(args.runs, args.out, model, min_quality=args.min_quality)
    print(format_export_table(report))
    print(f'wrote {args.out}: {report["frames_kept"]} frames')
    return 0 if report['frames_kept'] else 1

"""`mirror-pose render`: the fitted bodies drawn over the frames."""

from mirror_pose_ros.cli.common import add_model_arg

NAME = 'render'
PARSER = dict(help='draw a fitted run over its video or images',
              description='Draw the fitted real body and reflection (shaded mesh, or '
                          'skeleton) and the mirror outline over the frames; on a '
                          'blank canvas when no video or images are given.')


def add_arguments(p):
    """The subcommand's flags."""
    add_model_arg(p)
    p.add_argument('run', help='fit output folder')
    p.add_argument('--video', default=None, help='the clip the annotations come from: its '
                   'frames matched to the fits by frame number, its rate kept')
    p.add_argument('--span', type=int, nargs=2, metavar=('FIRST', 'END'), default=None,
                   help='only frames FIRST to END - 1 (frame numbers; END -1: to the last)')
    p.add_argument('--fps', type=float, default=None,
                   help='output frame rate without --video (default: 30)')
    p.add_argument('--images', default=None, help='folder of the annotated images')
    p.add_argument('--out', required=True, help='OUT.mp4 or a folder for PNGs')
    p.add_argument('--skeleton', action='store_true', help='skeletons instead of meshes')
    p.add_argument('--3d', dest='side_view', action='store_true',
                   help='add a top-down view of camera, bodies and mirror')


def run(args):
    """Run the subcommand; returns its exit code."""
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.render.run import render_run

    model = load_body_model(args.model)
    count, missing = render_run(args.run, model, args.out, video=args.video, images=args.images,
                                skeleton=args.skeleton, side=args.side_view, fps=args.fps,
                                span=None if args.span is None else (
                                    args.span[0], None if args.span[1] < 0 else args.span[1]))
    note = f' ({missing} without a background image)' if missing else ''
    print(f'rendered {count} frames{note} to {args.out}')
    return 0

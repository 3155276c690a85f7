"""`mirror-pose live`: a video, image folder or image topic to fitted bodies in one ROS 2
process (detector, ingestion, calibration, fitting; a recorder with --record)."""

from mirror_pose_ros.cli.pipeline import add_arguments  # noqa: F401 (flags passed through)

NAME = 'live'
PARSER = dict(add_help=False, help='a video, image folder or image topic to fitted bodies '
              'live, in one process over ROS 2 (see `mirror-pose live --help`)')


def run(args):
    """Run the subcommand (its own parser: mirror_pose_ros.ros.live); its exit code."""
    from mirror_pose_ros.ros.live import main
    return main(args.rest, prog='mirror-pose live')

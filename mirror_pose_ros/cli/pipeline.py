"""`mirror-pose pipeline`: ingestion, calibration and fitting in one ROS 2 process."""

import argparse

NAME = 'pipeline'
PARSER = dict(add_help=False,
              help='ingestion, calibration and fitting (and a recorder) in one '
                   'process over ROS 2 (see `mirror-pose pipeline --help`)')


def add_arguments(p):
    """The subcommand's flags."""
    p.add_argument('rest', nargs=argparse.REMAINDER)


def run(args):
    """Run the subcommand; returns its exit code."""
    from mirror_pose_ros.ros.pipeline import main as pipeline_main

    return pipeline_main(args.rest, prog='mirror-pose pipeline')

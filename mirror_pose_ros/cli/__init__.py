"""``mirror-pose``: the command line of mirror_pose_ros.

Thin: one module per subcommand (``NAME``, ``PARSER`` (help, description),
``add_arguments(parser)``, ``run(args)`` -> exit code), each parsing its arguments,
calling the ROS-free core (or the ROS layer) and printing. Exit codes: 0 done, 1 nothing
usable came out, 2 bad input (one line on stderr), 130 interrupted (docs/cli.md).
"""

import argparse
import logging
import sys

from mirror_pose_ros.ros.env import apply_node_defaults

LOG = logging.getLogger('mirror_pose_ros')
COMMANDS = ('model_info', 'bench', 'synth', 'detect', 'calibrate', 'demo', 'pipeline', 'live',
            'fit', 'batch', 'export_dataset', 'render')


class _Help(argparse.HelpFormatter):
    """Help that shows each option's default (unless the text already does, or it has none:
    None, False)."""

    def _get_help_string(self, action):
        text = action.help or ''
        none = action.default is None or action.default is False or \
            action.default == argparse.SUPPRESS  # (0 is a default: `in (None, False)` is not)
        if action.option_strings and not none and 'default' not in text:
            text += ' (default: %(default)s)'
        return text


def build_parser():
    """The ``mirror-pose`` argument parser, one subparser per module of COMMANDS."""
    import importlib

    parser = argparse.ArgumentParser(
        prog='mirror-pose',
        description='3D human pose from a person and their mirror reflection '
                    '(Fang et al., CVPR 2021), offline and on ROS 2.')
    parser.add_argument('-v', '--verbose', action='store_true', help='debug logging')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    for name in COMMANDS:
        module = importlib.import_module(f'mirror_pose_ros.cli.{name}')
        p = sub.add_parser(module.NAME, formatter_class=_Help, **module.PARSER)
        module.add_arguments(p)
        p.set_defaults(func=module.run)
    return parser


def main(argv=None):
    """Run ``mirror-pose``; returns the exit code."""
    apply_node_defaults()  # (demo and the tools' runs take a domain of their own)
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] in (['pipeline'], ['live']):  # their own options, --help included
        import importlib
        module = importlib.import_module(f'mirror_pose_ros.cli.{argv[0]}')
        return module.run(argparse.Namespace(rest=argv[1:]))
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

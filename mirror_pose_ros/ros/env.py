"""ROS 2 environment safety, shared by make, the tests and the CLI.

Two levels, both keeping DDS discovery on this machine (Kilted reads
ROS_AUTOMATIC_DISCOVERY_RANGE and ignores ROS_LOCALHOST_ONLY):

* :func:`apply_node_defaults`, what every node a user starts applies (its ``main``,
  ``mirror-pose pipeline``): LOCALHOST discovery, and otherwise ROS's own defaults, so
  that nodes started one per shell meet on the ROS default domain (or the
  ROS_DOMAIN_ID the user set);
* :func:`apply_ros_safety`, for the project's own multi-process runs (tests, demo,
  tools): also a domain of the run's own and a temporary log folder, which the run's
  children inherit.

This module imports no rclpy: call them before rclpy is imported, or run a command
under the run-level settings::

    python -m mirror_pose_ros.ros.env -- pytest test
    eval "$(python -m mirror_pose_ros.ros.env --export)"

Set ``MIRROR_POSE_DISCOVERY_RANGE=SUBNET`` explicitly to talk to other machines
(a real robot); nothing here ever does that by default.
"""

import os
import sys
import tempfile

SAFE_KEYS = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'ROS_LOG_DIR',
             'RMW_IMPLEMENTATION')


def per_run_domain_id(pid=None):
    """A domain id for this run, 1..100, away from the default 0 (DDS allows 0..232)."""
    return 1 + (pid if pid is not None else os.getpid()) % 100


def apply_node_defaults(environ=None):
    """LOCALHOST discovery (unless MIRROR_POSE_DISCOVERY_RANGE says otherwise) and no
    static peers in ``environ`` (default os.environ); ROS_DOMAIN_ID and ROS_LOG_DIR are
    left as they are (unset: ROS's defaults, domain 0 and ~/.ros/log). Returns it."""
    env = os.environ if environ is None else environ
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env.get('MIRROR_POSE_DISCOVERY_RANGE', 'LOCALHOST')
    env.pop('ROS_STATIC_PEERS', None)
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    return env


def apply_ros_safety(environ=None):
    """Set the safe ROS variables in ``environ`` (default os.environ); returns it.

    ROS_DOMAIN_ID and ROS_LOG_DIR are kept when already set (children of one run
    share them); the discovery range is always LOCALHOST unless the user opted out.
    """
    env = apply_node_defaults(environ)
    if not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(per_run_domain_id())
    if not env.get('ROS_LOG_DIR'):
        env['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='mirror_pose_roslog_')
    return env


def main(argv=None):
    """``python -m mirror_pose_ros.ros.env -- CMD``: run CMD under the ROS safety settings."""
    argv = list(sys.argv[1:] if argv is None else argv)
    env = apply_ros_safety(dict(os.environ))
    if argv[:1] == ['--export']:
        for key in SAFE_KEYS:
            print(f'export {key}={env[key]}')
        return 0
    if argv[:1] == ['--']:
        argv = argv[1:]
    if not argv:
        print(__doc__.strip().split('\n\n')[0])
        for key in SAFE_KEYS:
            print(f'{key}={env[key]}')
        return 0
    os.execvpe(argv[0], argv, env)


if __name__ == '__main__':
    sys.exit(main())

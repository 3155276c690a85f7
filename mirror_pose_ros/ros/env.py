"""ROS 2 environment safety, shared by make, the tests and the CLI.

Every process that may start ROS must keep DDS discovery on this machine
(Kilted reads ROS_AUTOMATIC_DISCOVERY_RANGE and ignores ROS_LOCALHOST_ONLY),
use a domain of its own and log into a temporary folder. This module imports
no rclpy: call :func:`apply_ros_safety` before rclpy is imported, or run a
command under it::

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


def apply_ros_safety(environ=None):
    """Set the safe ROS variables in ``environ`` (default os.environ); returns it.

    ROS_DOMAIN_ID and ROS_LOG_DIR are kept when already set (children of one run
    share them); the discovery range is always LOCALHOST unless the user opted out.
    """
    env = os.environ if environ is None else environ
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = env.get('MIRROR_POSE_DISCOVERY_RANGE', 'LOCALHOST')
    env.pop('ROS_STATIC_PEERS', None)
    if not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(per_run_domain_id())
    if not env.get('ROS_LOG_DIR'):
        env['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='mirror_pose_roslog_')
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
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

"""``python -m mirror_pose_ros.cli``: the ``mirror-pose`` command."""

import sys

from mirror_pose_ros.cli import main

sys.exit(main())

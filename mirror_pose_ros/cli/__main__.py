import sys

from mirror_pose_ros.cli import main

sys.exit(main())

"""ROS 2 nodes (rclpy). Importing this package caps the BLAS / OpenMP thread pools of the
node processes at one thread unless the user set them: each node's numeric work is small
and single-threaded by design, and on a small machine several nodes' spinning BLAS pools
starve each other (measured: a 75x51 SVD taking 19 ms instead of 2 ms next to a busy
core)."""

import os

for _key in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_key, '1')

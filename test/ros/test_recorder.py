"""mcap_recorder killed with SIGKILL mid-capture: what it had for more than one flush period
(1 s) is on disk and read back by the capture reader (it once lost everything: 0 bytes)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

TOOL = Path(__file__).resolve().parents[2] / 'tools' / 'bench_recorder.py'


def test_sigkill_loses_at_most_the_last_flush_period(tmp_path):
    run = subprocess.run([sys.executable, str(TOOL), '--seconds', '3', '--rate', '30'],
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr
    r = json.loads(run.stdout.strip().splitlines()[-1])
    assert r['published'] == 90 and r['published_before_window'] >= 55
    assert r['read_back_before_window'] >= 0.97 * r['published_before_window'], r
    assert r['truncated']  # no summary: the file was never closed


def test_recorder_subscribes_with_the_qos_its_publishers_offer():
    """A transient-local subscription never matches a volatile publisher, nor a reliable one
    a best-effort publisher: the recorder takes what every publisher of a topic offers, and
    so gets the kept history of the fitted outputs when it matches late."""
    import rclpy
    from rclpy.qos import DurabilityPolicy as D
    from rclpy.qos import QoSProfile
    from rclpy.qos import ReliabilityPolicy as R
    from std_msgs.msg import String

    from mirror_pose_ros.ros import common
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('qos_probe', context=context)
    try:
        node.create_publisher(String, 'kept', common.KEPT)
        node.create_publisher(String, 'mixed', common.KEPT)
        node.create_publisher(String, 'mixed', common.STREAM)
        node.create_publisher(String, 'sensor', QoSProfile(depth=1,
                                                           reliability=R.BEST_EFFORT))
        got = {t: common.offered_qos(node, f'/{t}', common.STREAM)
               for t in ('kept', 'mixed', 'sensor', 'nobody')}
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert (got['kept'].durability, got['kept'].reliability, got['kept'].depth) == \
        (D.TRANSIENT_LOCAL, R.RELIABLE, 50)
    assert (got['mixed'].durability, got['mixed'].reliability) == (D.VOLATILE, R.RELIABLE)
    assert (got['sensor'].durability, got['sensor'].reliability) == (D.VOLATILE,
                                                                    R.BEST_EFFORT)
    assert got['nobody'] is common.STREAM

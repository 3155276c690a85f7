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

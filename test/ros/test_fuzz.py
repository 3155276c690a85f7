"""A seeded fuzz of the three live nodes (bounded: 400 messages, ~20 s): valid, malformed and
hostile messages on keypoints, observation, camera_info and mirror/plane. No node dies, and
a valid stream afterwards is fitted frame for frame. tools/fuzz_nodes.py runs the long one."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

TOOL = Path(__file__).resolve().parents[2] / 'tools' / 'fuzz_nodes.py'


def test_nodes_survive_a_seeded_fuzz_and_fit_a_valid_stream_after_it():
    run = subprocess.run([sys.executable, str(TOOL), '--count', '400', '--seed', '7',
                          '--after', '10'], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    r = json.loads(run.stdout.strip().splitlines()[-1])
    assert sum(r['sent'].values()) == 400 and min(r['sent'].values()) >= 3
    assert set(r['exit_codes_end'].values()) == {None}, r['exit_codes_end']
    assert r['valid_out'] == r['valid_in'] == 10

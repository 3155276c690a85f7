"""tools/bench_crowd.py --pairing-only: the pairing bench without fitting."""

import subprocess
import sys
from pathlib import Path

TOOL = Path(__file__).resolve().parents[2] / 'tools' / 'bench_crowd.py'


def test_pairing_only_prints_one_row_per_people_count():
    proc = subprocess.run([sys.executable, str(TOOL), '--people', '2', '3', '--seeds', '0',
                           '--frames', '20', '--pairing-only'],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert lines[0].split() == ['people', 'paired', 'wrong', 'switch/1k', 'ms/frame',
                                'paired,', '4+', 'common']
    rows = {int(line.split()[0]): line.split() for line in lines[1:]}
    assert sorted(rows) == [2, 3]
    for row in rows.values():
        # seed 0's first 20 frames: every visible pair paired, none wrong, no switch
        assert float(row[1].rstrip('%')) >= 95.0 and int(row[2]) == 0 and row[3] == '0.00'
        # (those sharing 4+ joints with their reflection: a subset, paired at least as well)
        assert float(row[5].rstrip('%')) >= float(row[1].rstrip('%'))

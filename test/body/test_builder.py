"""The builder reproduces the committed embedded model (needs anny, build-time only)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mirror_pose_ros.body.io import EMBEDDED_MODEL

pytest.importorskip('anny')
ROOT = Path(__file__).resolve().parents[2]


def test_builder_reproduces_committed_model(tmp_path):
    with np.load(EMBEDDED_MODEL) as z:
        committed = {k: z[k] for k in z.files}
    source = str(committed['meta_source'])  # 'anny 0.6.2, 2000 phenotypes, seed 0'
    samples = int(source.split(',')[1].split()[0])
    seed = int(source.split('seed')[1])
    out = tmp_path / 'rebuilt.npz'
    subprocess.run([sys.executable, str(ROOT / 'tools' / 'build_embedded_model.py'),
                    '--out', str(out), '--samples', str(samples), '--seed', str(seed)],
                   check=True, cwd=ROOT, timeout=1200)
    with np.load(out) as z:
        rebuilt = {k: z[k] for k in z.files}
    assert sorted(rebuilt) == sorted(committed)
    for key in ('kintree_table', 'mirror_vertex_perm', 'foot_vertex_ids'):
        assert np.array_equal(rebuilt[key], committed[key]), key
    assert_same_mesh(rebuilt['f'], committed['f'])
    for key in ('v_template', 'shapedirs', 'weights', 'J_regressor', 'coco17_regressor'):
        assert np.allclose(rebuilt[key], committed[key], atol=1e-5), key


def assert_same_mesh(rebuilt, committed, most=24):
    """The same triangles, but for quads split along their other diagonal. anny splits
    each quad along its shorter diagonal, measured in float32 on its raw template; a few
    quads whose diagonals nearly tie split by the CPU's rounding (on one machine 6 quads,
    3 and their mirror images). Each differing quad: two consecutive rows that cover the
    same 4 vertices; at most ``most`` rows differ."""
    assert rebuilt.shape == committed.shape
    rows = np.nonzero((rebuilt != committed).any(1))[0]
    assert len(rows) <= most and len(rows) % 2 == 0, rows
    for r, r2 in zip(rows[::2], rows[1::2]):
        quad = set(committed[r]) | set(committed[r2])
        assert r2 == r + 1 and len(quad) == 4, (r, r2)
        assert set(rebuilt[r]) | set(rebuilt[r2]) == quad, (r, r2)

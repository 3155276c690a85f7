"""Calibration from annotation folders written by the generator, and the CLI's JSON."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mirror_pose_ros.eval import metrics
from mirror_pose_ros.geometry.calibration import calibrate, read_edges_file
from mirror_pose_ros.io.annotations import read_folder
from mirror_pose_ros.synth.scene import NoiseConfig, make_scene
from mirror_pose_ros.synth.write import write_scene


@pytest.fixture(scope='module')
def clip(body_model, tmp_path_factory):
    rng = np.random.default_rng(4)
    scene = make_scene(body_model, rng, frames=30, motion='arm_raises')
    out = tmp_path_factory.mktemp('clip')
    return scene, write_scene(scene, out, ids=False, shuffle_rng=rng)


def test_calibrate_from_keypoints_and_mirror_edges(clip):
    scene, annots = clip
    frames, errors = read_folder(annots)
    assert not errors and len(frames) == 30
    cal = calibrate(frames, scene.image_size)
    assert cal.focal_source == 'edges'
    assert abs(cal.focal_px - scene.K[0, 0]) / scene.K[0, 0] < 0.02
    assert metrics.normal_angle_deg(cal.normal, scene.plane_normal) < 1.0
    assert cal.inliers > 0.8 * cal.correspondences
    # Roles came from geometry (IDs were removed and the people shuffled).
    assert len(cal.roles) == 30 and all(r['source'] == 'geometry' for r in cal.roles.values())
    for name, r in cal.roles.items():
        people = json.load(open(annots / f'{name}.json'))['annots']
        # The real person is the larger one here; check against the written keypoints.
        real_kp = np.asarray(people[r['real']]['keypoints'])
        assert np.allclose(real_kp[:, :2], scene.kp2d[int(name), :, :2], atol=1e-2)


def test_known_focal_gives_normal_within_a_degree(clip):
    scene, annots = clip
    frames, _ = read_folder(annots)
    cal = calibrate(frames, scene.image_size, edges={}, focal=scene.K[0, 0])
    assert cal.focal_source == 'given'
    assert metrics.normal_angle_deg(cal.normal, scene.plane_normal) < 1.0


def test_no_lines_and_no_focal_is_reported_not_guessed(clip):
    scene, annots = clip
    frames, _ = read_folder(annots)
    cal = calibrate(frames, scene.image_size, edges={})
    assert cal.focal_px is None and cal.K is None and cal.normal is None
    assert cal.v0 is not None
    assert any('no mirror-edge lines' in e['reason'] for e in cal.errors)


def test_degenerate_inputs_give_clear_errors_not_nan(tmp_path, body_model):
    from mirror_pose_ros.io.annotations import Frame, Person
    kp = np.zeros((25, 3))
    kp[0] = [100, 100, 1.0]
    frames = [Frame(name='000000', path='', image_size=(1920, 1080),
                    people=[Person(kp, 0), Person(kp + [10, 0, 0], 1)])]
    cal = calibrate(frames, (1920, 1080))
    assert cal.v0 is None and cal.method == 'failed'
    assert 'at least 2 usable segments' in cal.errors[-1]['reason']
    json.dumps(cal.to_json(), allow_nan=False)  # serializable: no NaN, no inf


def test_edges_file_formats(tmp_path):
    path = tmp_path / 'edges.yaml'
    path.write_text('parallel: [[[0, 0], [100, 10]], [[0, 50], [100, 62]]]\nvertical: []\n')
    edges = read_edges_file(path)
    assert edges['parallel'].shape == (2, 2, 2) and edges['vertical'].shape == (0, 2, 2)
    path.write_text(json.dumps([[[[0, 0, 1], [10, 1, 1]]], [], []]))  # EasyMocap layout
    assert read_edges_file(path)['parallel'].shape == (1, 2, 2)
    path.write_text('parallel: [[1, 2, 3]]\n')
    with pytest.raises(ValueError, match='segments'):
        read_edges_file(path)


def test_calibrate_cli_writes_the_documented_json(clip, tmp_path):
    scene, annots = clip
    out = tmp_path / 'cal.json'
    proc = subprocess.run([sys.executable, '-m', 'mirror_pose_ros.cli', 'calibrate',
                           str(annots), '--json', str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert 'focal:' in proc.stdout and 'inliers:' in proc.stdout
    data = json.loads(out.read_text())
    for key in ('v0', 'v1', 'focal_px', 'K', 'normal', 'inliers', 'correspondences', 'method',
                'roles', 'errors'):
        assert key in data
    assert len(data['v0']) == 3 and np.array(data['K']).shape == (3, 3)
    assert set(data['roles']['000000']) >= {'real', 'mirror'}


def test_calibrate_the_seed_3_squat_clip(body_model, tmp_path):
    """`mirror-pose synth DIR --seed 3 --frames 30 --motion squat` then `calibrate`/`fit`
    once died with ZeroDivisionError: a vanishing point's refinement left no inlier. Its
    edges give the focal within 2% (1427 vs 1445 px when written)."""
    from mirror_pose_ros.io.annotations import read_folder
    from mirror_pose_ros.synth.scene import make_scene, NoiseConfig
    from mirror_pose_ros.synth.write import write_scene

    rng = np.random.default_rng(3)
    scene = make_scene(body_model, rng, frames=30, motion='squat',
                       noise=NoiseConfig().scaled(1.0))
    frames, _ = read_folder(write_scene(scene, tmp_path))
    cal = calibrate(frames, scene.image_size)
    assert cal.v0 is not None and cal.focal_source == 'edges'
    assert abs(cal.focal_px - scene.K[0, 0]) < 0.02 * scene.K[0, 0]


def test_every_pair_of_a_several_people_folder_calibrates(body_model):
    """The vanishing point takes every slotted pair's correspondences (ids 2k / 2k + 1),
    not only the first pair's: with 3 people, about three times as many, and a normal no
    worse than from the first pair alone (seed 1: 0.11 deg from it, 0.04 from all)."""
    from mirror_pose_ros.io.annotations import Frame, Person
    from mirror_pose_ros.synth.crowd import make_crowd
    # (unoccluded: the scene as written, before synth/occlusion.py)
    crowd = make_crowd(body_model, np.random.default_rng(1), people=3, frames=30,
                       noise=NoiseConfig(hidden_drop=0.0))

    def frames(people):
        out = []
        for t, (dets, truth) in enumerate(zip(crowd.frames, crowd.truth)):
            by = {(k, view): kp for kp, (k, view) in zip(dets, truth)}
            out.append(Frame(name=f'{t:06d}', path='', image_size=crowd.scene.image_size,
                             people=[Person(by[k, v], 2 * k + v) for k in range(people)
                                     for v in (0, 1) if (k, 0) in by and (k, 1) in by]))
        return out
    one = calibrate(frames(1), crowd.scene.image_size, K=crowd.scene.K)
    every = calibrate(frames(3), crowd.scene.image_size, K=crowd.scene.K)
    assert every.correspondences > 2.5 * one.correspondences
    err_one = metrics.normal_angle_deg(one.normal, crowd.scene.plane_normal)
    err_every = metrics.normal_angle_deg(every.normal, crowd.scene.plane_normal)
    # (0.12 deg from one pair, 0.03 from every pair when written)
    assert err_every <= err_one and err_every < 0.5, (err_every, err_one)

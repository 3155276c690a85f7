"""`mirror-pose detect` and `mirror-pose fit VIDEO` on rendered clips and on bad input."""

import json

import cv2
import numpy as np
import pytest

from mirror_pose_ros.cli import main


def test_detect_writes_paired_annotations_and_a_summary(rendered, tmp_path, capsys):
    scene, frames, clip = rendered
    assert main(['detect', str(clip), '--out', str(tmp_path), '--quiet']) == 0
    line = capsys.readouterr().out
    assert '12 frames: 2+ people in 12 (100.0%), paired 12 (100.0%' in line
    files = sorted((tmp_path / 'annots').glob('*.json'))
    assert len(files) == 12
    errors = []  # per frame and view: median pixel error of the confident keypoints
    for t, f in enumerate(files):
        data = json.loads(f.read_text())
        assert (data['width'], data['height']) == scene.image_size
        assert sorted(a['personID'] for a in data['annots']) == [0, 1]
        for a in data['annots']:  # personID 0: the person, 1: the reflection
            kp = np.array(a['keypoints'])
            truth = (scene.clean2d, scene.mirror_clean2d)[a['personID']][t]
            seen = kp[:, 2] > 0.5
            errors.append(np.median(np.linalg.norm(kp[seen, :2] - truth[seen, :2], axis=1)))
    # Each view's keypoints on its own body (a swapped pair is hundreds of pixels off; the
    # landmarks are not the model's joints, so a few to ~15 px at this size)
    assert max(errors) < 30.0, errors
    summary = json.loads((tmp_path / 'detect_summary.json').read_text())
    assert summary['frames'] == 12 and summary['frames_paired'] == 12
    print(f'detect: median keypoint error {np.median(errors):.1f} px, max {max(errors):.1f}')


def test_detect_an_image_folder(rendered, tmp_path, capsys):
    _, frames, _ = rendered
    images = tmp_path / 'images'
    images.mkdir()
    for i, img in enumerate(frames[:3]):
        cv2.imwrite(str(images / f'img_{i:03d}.png'), img)
    assert main(['detect', str(images), '--out', str(tmp_path / 'out'), '--quiet']) == 0
    names = sorted(p.stem for p in (tmp_path / 'out' / 'annots').glob('*.json'))
    assert names == ['img_000', 'img_001', 'img_002']   # named after their images


@pytest.mark.parametrize('make, message', [
    (lambda p: p.joinpath('clip.mp4').write_bytes(b'\x00' * 4096) and p / 'clip.mp4',
     'not a readable video'),
    (lambda p: p / 'missing.mp4', 'no such file or folder'),
    (lambda p: p.joinpath('empty').mkdir() or p / 'empty', 'no images'),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, make, message):
    path = make(tmp_path)
    assert main(['detect', str(path), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_fit_a_video_detects_then_fits(rendered, tmp_path, capsys):
    scene, _, clip = rendered
    assert main(['fit', str(clip), '--out', str(tmp_path), '--quiet']) == 0
    summary = json.loads((tmp_path / 'summary.json').read_text())
    assert summary['frames_fitted'] == 12
    assert summary['reproj_px_median_real'] < 12 and summary['reproj_px_median_mirror'] < 12
    # The annotation-free focal, here on pixels through the real detector.
    assert abs(summary['focal_px'] / scene.K[0, 0] - 1) < 0.2
    assert 'hfov' in capsys.readouterr().out


def test_fov_gives_the_focal(rendered, tmp_path, capsys):
    _, _, clip = rendered
    # 90 degrees over 1920 px: f = 960 / tan(45 deg) = 960 px.
    assert main(['fit', str(clip), '--out', str(tmp_path), '--quiet', '--fov', '90',
                 '--limit', '3']) == 0
    summary = json.loads((tmp_path / 'summary.json').read_text())
    assert summary['focal_px'] == pytest.approx(960.0)
    assert summary['focal_source'] == 'given fov'
    assert main(['fit', str(clip), '--out', str(tmp_path), '--fov', '90',
                 '--focal', '900']) == 2

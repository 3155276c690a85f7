import json

import numpy as np
import pytest

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.io.annotations import AnnotationError, read_folder, read_frame, \
    write_easymocap_frame


def test_easymocap_roundtrip(tmp_path):
    kp = np.random.default_rng(0).uniform(0, 500, (25, 3))
    write_easymocap_frame(tmp_path / '000003.json', 'images/000003.jpg', (640, 480),
                          [(0, kp), (1, kp + 1)], K=np.eye(3))
    fr = read_frame(tmp_path / '000003.json')
    assert fr.name == '000003' and fr.image_size == (640, 480) and fr.image.endswith('.jpg')
    assert [p.person_id for p in fr.people] == [0, 1]
    assert np.allclose(fr.people[0].keypoints, kp, atol=1e-3) and np.allclose(fr.K, np.eye(3))
    assert not list(tmp_path.glob('*.tmp'))  # atomic write left nothing behind


def test_openpose_coco18_and_coco17_are_converted(tmp_path):
    coco18 = np.zeros((18, 3))
    coco18[8] = [10, 20, 0.9]   # right hip
    coco18[11] = [30, 20, 0.8]  # left hip
    (tmp_path / 'a.json').write_text(json.dumps(
        {'people': [{'pose_keypoints_2d': coco18.reshape(-1).tolist()}]}))
    kp = read_frame(tmp_path / 'a.json').people[0].keypoints
    assert kp.shape == (25, 3)
    assert np.allclose(kp[kpfmt.BODY25.index('mid_hip')], [20, 20, 0.8])
    coco17 = np.ones((17, 3))
    (tmp_path / 'b.json').write_text(json.dumps(
        {'people': [{'pose_keypoints_2d': coco17.reshape(-1).tolist()}]}))
    assert read_frame(tmp_path / 'b.json').people[0].keypoints.shape == (25, 3)


@pytest.mark.parametrize('content, message', [
    ('{not json', 'malformed JSON'),
    ('[1, 2]', 'expected a JSON object'),
    ('{"foo": 1}', 'neither EasyMocap'),
    ('{"annots": [{"personID": 0}]}', 'has no keypoints'),
    ('{"people": [{"pose_keypoints_2d": [1, 2, 3, 4]}]}', 'not a multiple of 3'),
    ('{"people": [{"pose_keypoints_2d": [1, 2, 3]}]}', '1 keypoints per person'),
])
def test_bad_files_name_the_file_and_the_problem(tmp_path, content, message):
    path = tmp_path / 'bad.json'
    path.write_text(content)
    with pytest.raises(AnnotationError, match=message) as info:
        read_frame(path)
    assert 'bad.json' in str(info.value)


def test_folder_reader_skips_bad_files_and_counts_them(tmp_path):
    write_easymocap_frame(tmp_path / '000000.json', 'x.jpg', (10, 10), [(0, np.ones((25, 3)))])
    (tmp_path / '000001.json').write_text('{broken')
    frames, errors = read_folder(tmp_path)
    assert len(frames) == 1 and len(errors) == 1 and errors[0]['frame'] == '000001'
    with pytest.raises(AnnotationError, match='no .json'):
        read_folder(_empty(tmp_path))


def _empty(tmp_path):
    d = tmp_path / 'empty'
    d.mkdir()
    return d

import json

import numpy as np
import pytest

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.io.annotations import AnnotationError, folder_repairs, read_folder, \
    read_frame, write_easymocap_frame


def test_easymocap_roundtrip(tmp_path):
    kp = np.random.default_rng(0).uniform(0, 1, (25, 3)) * [500, 400, 0.5]
    K = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]])
    write_easymocap_frame(tmp_path / '000003.json', 'images/000003.jpg', (640, 480),
                          [(0, kp), (1, kp + 0.1)], K=K)
    fr = read_frame(tmp_path / '000003.json')
    assert fr.name == '000003' and fr.image_size == (640, 480) and fr.image.endswith('.jpg')
    assert [p.person_id for p in fr.people] == [0, 1]
    assert np.allclose(fr.people[0].keypoints, kp, atol=1e-3) and np.allclose(fr.K, K)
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
    ('{"people": [{"pose_keypoints_2d": [1, 2, 0.3]}]}', '1 keypoints per person'),
    # each once a traceback or an unnamed 'could not convert string to float'
    ('{"annots": 5}', 'annots: expected a list, found int'),
    ('{"annots": [5]}', r'annots\[0\] has no keypoints'),
    ('{"width": null, "height": 10, "annots": []}', 'width: expected an integer'),
    ('{"width": 0, "height": 10, "annots": []}', 'width: 0 is below 1'),
    ('{"annots": [{"keypoints": "1, 2, 3"}]}', r'annots\[0\] keypoints: expected numbers'),
    ('{"annots": [{"keypoints": [["1", 2, 0.5]]}]}', "found str '1'"),
    ('{"annots": [{"keypoints": [[1, 2, 0.5], [1, 2]]}]}', 'not a regular array'),
    ('{"annots": [{"keypoints": [[1, 2, NaN]]}]}', r'contains NaN or inf \(nan at joint 0, c\)'),
    ('{"annots": [{"personID": "zero", "keypoints": [[1, 2, 0.5]]}]}',
     r'annots\[0\] personID: expected an integer, found str'),
    ('{"annots": [{"personID": true, "keypoints": [[1, 2, 0.5]]}]}', 'found bool'),
    ('{"annots": [], "K": [["a", 0, 0], [0, 1, 0], [0, 0, 1]]}', 'K: expected numbers'),
    ('{"annots": [], "K": [1, 2, 3]}', r'K must be 3 x 3'),
    ('{"annots": [], "width": 640, "height": 480, "K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}',
     'K fx: focal 1 px outside'),
    ('{"annots": [], "vanish_line": 3}', 'vanish_line: expected a list'),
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
    (tmp_path / '000002.json').write_text('{"annots": [{"keypoints": "x"}]}')
    frames, errors = read_folder(tmp_path)
    assert len(frames) == 1 and [e['frame'] for e in errors] == ['000001', '000002']
    assert 'keypoints: expected numbers' in errors[1]['reason']
    with pytest.raises(AnnotationError, match='no .json'):
        read_folder(_empty(tmp_path))


def _empty(tmp_path):
    d = tmp_path / 'empty'
    d.mkdir()
    return d


def test_confidences_outside_0_1_are_repaired_counted_and_named(tmp_path):
    """As annotators and detectors write them: 1.06 (above 1) and -1 (not labelled). The
    frame is kept, the values clamped (-1: 0, not seen), each counted with its first
    example unrounded."""
    kp = np.c_[np.arange(25) * 10.0 + 5, np.full(25, 50.0), np.full(25, 0.8)]
    kp[11, 2], kp[12, 2], kp[3, 2] = 1.06, 1.0125, -1.0
    write_easymocap_frame(tmp_path / '000000.json', 'x.jpg', (640, 480),
                          [(0, kp), (1, np.c_[kp[:, :2] + 300, kp[:, 2:]])])
    write_easymocap_frame(tmp_path / '000001.json', 'x.jpg', (640, 480),
                          [(0, np.c_[kp[:, :2], np.full(25, 0.8)])])
    frames, errors = read_folder(tmp_path)
    assert errors == [] and len(frames) == 2
    got = frames[0].people[0].keypoints
    assert got[11, 2] == 1.0 and got[12, 2] == 1.0 and got[3, 2] == 0.0
    assert np.allclose(got[:, :2], kp[:, :2]) and got[0, 2] == 0.8
    assert frames[1].repairs is None
    repairs = folder_repairs(frames)
    assert repairs.counts == {'confidence > 1': 4, 'confidence < 0': 2}  # both people
    assert repairs.examples['confidence > 1'].startswith('confidence 1.0600 at joint 11 in ')
    assert '000000.json: annots[0]' in repairs.examples['confidence > 1']
    assert repairs.examples['confidence < 0'].startswith('confidence -1.0000 at joint 3')
    assert repairs.to_json()['confidence < 0']['values'] == 2
    assert '4 confidence > 1 clamped to 1' in repairs.line()

"""The ONNX backend on models these tests export from torch: each 'sees' the brightest spot
of its input (a soft arg-max, so the output depends on the pixels) and puts a person there,
with a duplicate (for the suppression) and a weak one (below the score)."""

import numpy as np
import pytest
import torch

from mirror_pose_ros.body.keypoints import BODY25, COCO17

pytestmark = pytest.mark.filterwarnings('ignore::DeprecationWarning',
                                       'ignore::torch.jit.TracerWarning')

SIZE = 320
# COCO-17 offsets from the spot, input pixels: nose 30 px above, shoulders +-20 px.
OFFSETS = np.zeros((17, 2), np.float32)
OFFSETS[COCO17.index('nose')] = (0, -30)
OFFSETS[COCO17.index('left_shoulder')] = (20, 0)
OFFSETS[COCO17.index('right_shoulder')] = (-20, 0)


class SpotPose(torch.nn.Module):
    def __init__(self, kind):
        super().__init__()
        self.kind = kind
        self.offsets = torch.as_tensor(OFFSETS)

    def forward(self, x):
        m = x.mean(1).flatten(1)                                   # (1, H*W)
        w = torch.softmax(m * (50.0 if self.kind == 'yolo' else 50.0 / 255), dim=1)
        ys, xs = torch.meshgrid(torch.arange(SIZE, dtype=torch.float32),
                                torch.arange(SIZE, dtype=torch.float32), indexing='ij')
        cx, cy = (w * xs.flatten()).sum(1), (w * ys.flatten()).sum(1)  # (1,)
        centre = torch.stack([cx, cy], -1)                          # (1, 2)
        rows = []
        for shift, score in ((0.0, 0.9), (3.0, 0.8), (150.0, 0.1)):
            c = centre + shift
            kp = torch.cat([self.offsets + c, torch.full((17, 1), 0.8)], 1)  # (17, 3)
            rows.append((c, score, kp))
        if self.kind == 'yolo':
            cols = [torch.cat([c[0], torch.tensor([100.0, 100.0, s]), kp.flatten()])
                    for c, s, kp in rows]
            return torch.stack(cols, 1)[None]                       # (1, 56, 3)
        dets = torch.stack([torch.cat([c[0] - 50, c[0] + 50, torch.tensor([s])])
                            for c, s, _ in rows])[None]             # (1, 3, 5)
        return dets, torch.stack([kp for _, _, kp in rows])[None]   # (1, 3, 17, 3)


def _export(kind, path):
    names = ['output0'] if kind == 'yolo' else ['dets', 'keypoints']
    torch.onnx.export(SpotPose(kind), torch.zeros(1, 3, SIZE, SIZE), str(path),
                      input_names=['images'], output_names=names, dynamo=False)
    return path


@pytest.mark.parametrize('kind', ['yolo', 'rtmo'])
def test_decoding_letterbox_suppression_and_layout(tmp_path, kind):
    from mirror_pose_ros.detect.onnx_pose import OnnxPose
    det = OnnxPose(_export(kind, tmp_path / f'{kind}.onnx'))
    assert det.kind == kind and det.size == SIZE
    img = np.zeros((480, 640, 3), np.uint8)
    img[90:111, 490:511] = 255              # the spot, centred on (500, 100)
    people = det(img)
    # 640 x 480 letterboxed into 320: scale 0.5, 40 px of padding above and below; the
    # duplicate is suppressed (YOLO; RTMO's own NMS would), the weak one is under 0.4.
    assert len(people) == (1 if kind == 'yolo' else 2)
    p = people[0]
    nose = p.body25[BODY25.index('nose')]
    assert nose[:2] == pytest.approx([500, 100 - 60], abs=2.0)   # 30 input px = 60 image px
    neck = p.body25[BODY25.index('neck')]
    assert neck[:2] == pytest.approx([500, 100], abs=2.0) and neck[2] == pytest.approx(0.8)
    assert p.body25[BODY25.index('left_big_toe'), 2] == 0.0     # COCO-17 has no feet
    assert p.box == pytest.approx([400, 0, 600, 200], abs=3.0)


def test_unloadable_models_are_one_line_errors(tmp_path):
    from mirror_pose_ros.detect.onnx_pose import OnnxPose
    bad = tmp_path / 'bad.onnx'
    bad.write_bytes(b'\x00garbage' * 50)
    with pytest.raises(RuntimeError, match='not a loadable ONNX model'):
        OnnxPose(bad)
    with pytest.raises(RuntimeError, match='not a loadable ONNX model'):
        OnnxPose(tmp_path / 'missing.onnx')


def test_detect_cli_with_an_onnx_model(tmp_path, capsys):
    """`mirror-pose detect --backend onnx`: the spot model on three frames of a moving
    spot: one person a frame, where the spot is; nobody to pair, so exit 1."""
    import json

    import cv2

    from mirror_pose_ros.cli import main
    model = _export('yolo', tmp_path / 'yolo.onnx')
    frames = tmp_path / 'frames'
    frames.mkdir()
    for i in range(3):
        img = np.zeros((480, 640, 3), np.uint8)
        img[90 + 5 * i:111 + 5 * i, 490:511] = 255
        cv2.imwrite(str(frames / f'{i:03d}.png'), img)
    assert main(['detect', str(frames), '--out', str(tmp_path / 'out'), '--quiet',
                 '--backend', 'onnx', '--onnx-model', str(model)]) == 1
    summary = json.loads((tmp_path / 'out' / 'detect_summary.json').read_text())
    assert summary['frames'] == 3 and summary['people_per_frame'] == {'1': 3}
    first = json.loads((tmp_path / 'out' / 'annots' / '000.json').read_text())
    nose = first['annots'][0]['keypoints'][0]
    assert nose[:2] == pytest.approx([500, 40], abs=2.0)
    assert main(['detect', str(frames), '--out', str(tmp_path / 'x'), '--backend', 'onnx']) \
        == 2
    assert 'needs a model file' in capsys.readouterr().err

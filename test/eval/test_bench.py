import cv2
import numpy as np

from mirror_pose_ros.eval.bench import format_calibration, format_focal_sweep, \
    plot_focal_sweep, run_calibration_bench, run_focal_sweep
from mirror_pose_ros.synth.scene import make_scenes


def test_focal_sweep_rows_and_plot(body_model, tmp_path):
    scenes = make_scenes(body_model, seed=2, sequences=1, frames=6)
    rows = run_focal_sweep(body_model, scenes, scales=(0.8, 1.0, 1.25))
    assert [r['focal_scale'] for r in rows] == [0.8, 1.0, 1.25]
    assert all(r['frames'] == 6 and np.isfinite(r['mpjpe_mm']) for r in rows)
    # The true focal fits best: the least pose error and a body placed at its depth (a
    # focal 20-25% off puts the body 0.5-1.2 m away and costs ~2x the N-MPJPE; written with
    # 19 / 37-38 mm N-MPJPE and 0.2 / 0.5-1.1 m MRPE here, seed 5 alike).
    low, true, high = rows
    assert true['n_mpjpe_mm'] < 30.0
    assert true['n_mpjpe_mm'] < min(low['n_mpjpe_mm'], high['n_mpjpe_mm'])
    assert true['mrpe_mm'] < min(low['mrpe_mm'], high['mrpe_mm'])
    text = format_focal_sweep(rows)
    assert '0.0%' in text.splitlines()[3]  # the 1.0 row is the reference
    png = plot_focal_sweep(rows, tmp_path / 'sweep.png')
    img = cv2.imread(str(png))
    assert img.shape == (400, 640, 3)
    blue = np.all(img == (200, 60, 20), axis=-1).sum()  # the MPJPE series (BGR)
    assert blue > 100


def test_calibration_table(body_model):
    scenes = make_scenes(body_model, seed=3, sequences=2, frames=12)
    cal = run_calibration_bench(scenes)  # no model: no annotation-free focal
    assert cal['normal_err_deg_gtK_median'] < 1.0
    assert cal['focal_err_pct_edges_median'] < 2.0
    assert cal['normal_err_deg_estK_median'] < 2.0
    assert cal['focal_err_pct_auto_median'] is None and cal['focal_auto_failures'] == 2
    assert 0.9 <= cal['role_accuracy'] <= 1.0
    assert 'role assignment accuracy' in format_calibration(cal)

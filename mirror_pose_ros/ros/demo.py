"""``mirror-pose demo``: the live pipeline end to end on a synthetic gym-mirror clip.

Writes a clip with ground truth (or takes ``--annots``), starts the nodes as separate
processes over DDS on loopback (recorder, fitting, calibration, ingestion at 30 fps),
watches the outputs, stops everything, reads the MCAP back and prints accuracy against
ground truth, output rate, latency and the MCAP path.
"""

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mirror_pose_ros.ros.env import apply_ros_safety

NODES = ('mcap_recorder', 'pose_fitting', 'mirror_calibration', 'keypoint_ingestion')


def _node_cmd(name, params):
    cmd = [sys.executable, '-m', f'mirror_pose_ros.ros.{name}', '--ros-args']
    for k, v in params.items():
        cmd += ['-p', f'{k}:={v}']
    return cmd


def _edges_from_annotation(annots, out):
    """The first frame's vanish_line as an edges file (None when there is none)."""
    first = sorted(Path(annots).glob('*.json'))[0]
    lines = json.load(open(first)).get('vanish_line')
    if not lines:
        return None
    with open(out, 'w') as fh:
        json.dump(lines, fh)
    return out


def run_demo(out_dir=None, annots=None, seed=0, frames=300, rate=30.0, log=print,
             queue_depth=30, skip_stale=True, offline=True, refit=True):
    """Run the demo; returns the report dict. ``queue_depth``: observations the fitting node
    queues; ``skip_stale``: it skips those 1.5 frame intervals late (live catch-up after a
    slow fit; False fits every queued frame, as replays do). ``offline``: on a synthetic
    clip, also fit it as the bench's reflect-seq row does (offline: shape pass, both
    directions) for the comparable figures (``offline_*`` keys); ``refit``: also refit the
    recorded capture the way ``mirror-pose fit capture.mcap`` does (``refit_*`` keys: the
    offline sequence fit of what the live stream saw, its calibration included)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray, PoseStamped
    from sensor_msgs.msg import CameraInfo

    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.io.annotations import read_frame
    from mirror_pose_ros.ros import common, convert

    apply_ros_safety()
    out = Path(out_dir or tempfile.mkdtemp(prefix='mirror_pose_demo_'))
    out.mkdir(parents=True, exist_ok=True)
    gt = scene = None
    if annots is None:
        from mirror_pose_ros.body.io import load_body_model
        from mirror_pose_ros.synth.scene import make_scene
        from mirror_pose_ros.synth.write import write_scene
        scene = make_scene(load_body_model(), np.random.default_rng(seed), frames=frames)
        annots = write_scene(scene, out / 'clip')
        gt = np.load(out / 'clip' / 'gt.npz')
        log(f'demo: synthetic {scene.motion} clip, {frames} frames, stature '
            f'{scene.stature:.2f} m, focal {scene.K[0, 0]:.0f} px -> {annots}')
    annots = Path(annots)
    files = sorted(annots.glob('*.json'))
    first = read_frame(files[0])
    size = first.image_size or (1920, 1080)
    edges = _edges_from_annotation(annots, out / 'edges.json')
    mcap_path = out / 'capture.mcap'
    params = {
        'mcap_recorder': {'output': str(mcap_path)},
        'pose_fitting': {'queue_depth': queue_depth, 'skip_stale': skip_stale},
        'mirror_calibration': {'image_width': size[0], 'image_height': size[1],
                               **({'edges_file': str(edges)} if edges else {})},
        'keypoint_ingestion': {'source': 'folder', 'folder': str(annots), 'rate': rate,
                               'wait_for_subscribers': 3},  # recorder, calibration, fitting
    }
    env = dict(os.environ)
    procs = {}
    logs = {}
    rclpy.init()
    node = rclpy.create_node('mirror_pose_demo')
    received, latencies, cams, planes, arrival, shapes = {}, [], [], [], {}, []
    t_first_out = t_last_out = None

    def on_joints(msg):
        nonlocal t_first_out, t_last_out
        now = time.time()
        t_first_out = t_first_out or now
        t_last_out = now
        stamp = convert.stamp_to_sec(msg.header.stamp)
        received[stamp] = np.array([(p.position.x, p.position.y, p.position.z)
                                    for p in msg.poses])
        arrival[stamp] = now
        if len(received) % 15 == 0:
            log(f'  frames out: {len(received)}')

    def on_diag(msg):
        for st in msg.status:
            if st.name == 'pose_fitting':
                kv = {v.key: v.value for v in st.values}
                if 'latency_ms' in kv:
                    latencies.append((convert.stamp_to_sec(msg.header.stamp),
                                      float(kv['latency_ms'])))
                if 'stature_m' in kv:
                    shapes.append((convert.stamp_to_sec(msg.header.stamp), kv['shape'],
                                   float(kv['stature_m'])))
    node.create_subscription(PoseArray, 'fit/joints3d', on_joints, common.STREAM)
    node.create_subscription(DiagnosticArray, 'diagnostics', on_diag, 50)
    node.create_subscription(CameraInfo, 'camera_info', lambda m: cams.append(m),
                             common.LATCHED)
    node.create_subscription(PoseStamped, 'fit/mirror_plane', lambda m: planes.append(m),
                             common.STREAM)
    try:
        for name in NODES[:3]:
            logs[name] = open(out / f'{name}.log', 'w')
            procs[name] = subprocess.Popen(_node_cmd(name, params[name]), env=env,
                                           stdout=logs[name], stderr=subprocess.STDOUT)
        deadline = time.time() + 60
        while time.time() < deadline and (node.count_subscribers('observation') < 3 or
                                          node.count_subscribers('fit/smpl') < 1 or
                                          node.count_publishers('fit/joints3d') < 1):
            rclpy.spin_once(node, timeout_sec=0.1)  # recorder, calibration, fitting ready
        time.sleep(1.0)
        logs['keypoint_ingestion'] = open(out / 'keypoint_ingestion.log', 'w')
        procs['keypoint_ingestion'] = subprocess.Popen(
            _node_cmd('keypoint_ingestion', params['keypoint_ingestion']), env=env,
            stdout=logs['keypoint_ingestion'], stderr=subprocess.STDOUT)
        log(f'demo: streaming {len(files)} frames at {rate:.0f} fps through ingestion -> '
            'calibration -> fitting')
        deadline = time.time() + len(files) / rate + 30
        while time.time() < deadline and len(received) < len(files):
            rclpy.spin_once(node, timeout_sec=0.05)
            if t_last_out and time.time() - t_last_out > 10:
                break
        settle = time.time() + 1.0  # let the recorder take the last messages too
        while time.time() < settle:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        for name in NODES:  # recorder first: everything received so far is written
            if name in procs and procs[name].poll() is None:
                procs[name].send_signal(signal.SIGINT)
                try:
                    procs[name].wait(timeout=15)
                except subprocess.TimeoutExpired:
                    procs[name].kill()
        for fh in logs.values():
            fh.close()
        node.destroy_node()
        rclpy.try_shutdown()
    counts = mcap_counts(mcap_path)
    report = {'frames_in': len(files), 'frames_out': len(received),
              'output_fps': _rate(list(arrival.values())),
              'latency_p50_ms': _percentile([v for _, v in latencies], 50),
              'latency_p99_ms': _percentile([v for _, v in latencies], 99),
              'mpjpe_mm': None, 'mrpe_mm': None, 'mrpe_scaled_mm': None,
              'normal_err_deg': None, 'focal_err_pct': None,
              'mcap': str(mcap_path), 'mcap_messages': counts}
    report.update(_shape_summary(shapes, received, scene))
    # Steady state: frames stamped at least 1 s after the first one (the first second holds
    # the cold start, ~0.2-0.3 s, during which the fitting queue drops frames).
    if received:
        start = min(received) + 1.0 - 1e-6
        steady = [arrival[t] for t in received if t >= start]
        report.update(frames_out_steady=len(steady), output_fps_steady=_rate(steady),
                      latency_p50_ms_steady=_percentile(
                          [v for t, v in latencies if t >= start], 50),
                      latency_p99_ms_steady=_percentile(
                          [v for t, v in latencies if t >= start], 99))
    if gt is not None and received:
        # The i-th recorded observation is the i-th annotation file: stamps -> frames.
        frame_of = {round(t, 6): i for i, t in enumerate(observation_stamps(mcap_path))}
        stamps = [t for t in sorted(received) if round(t, 6) in frame_of]
        idx = np.array([frame_of[round(t, 6)] for t in stamps], dtype=int)
        pred = np.stack([received[s] for s in stamps])
        truth = gt['kp3d'][idx]
        report['mpjpe_mm'] = float(metrics.mpjpe(pred, truth).mean())
        report['pa_mpjpe_mm'] = float(metrics.pa_mpjpe(pred, truth).mean())
        report['mrpe_mm'] = float(metrics.mrpe(pred, truth).mean())
        report['mrpe_scaled_mm'] = float(metrics.scale_aligned_mrpe(pred, truth).mean())
        if planes:
            n, _ = convert.msg_to_plane(planes[-1])
            report['normal_err_deg'] = metrics.normal_angle_deg(n, gt['plane_normal'])
        if cams:
            f = float(cams[-1].k[0])
            report['focal_err_pct'] = 100.0 * abs(f - gt['K'][0, 0]) / gt['K'][0, 0]
    if offline and scene is not None:
        log('demo: the same clip offline, as the bench\'s reflect-seq row fits it')
        report.update(offline_reference(scene))
    if refit and gt is not None and counts.get('/observation'):
        log('demo: refitting the capture offline (mirror-pose fit capture.mcap)')
        report.update(refit_capture(mcap_path, out / 'refit', gt))
    return report


def _shape_summary(shapes, received, scene):
    """The stream's beta from pose_fitting's diagnostics [(stamp, shape, stature)]: keys
    ``stature_m`` (the last frame's), ``shape`` (its state), ``shape_locked_after_s``
    (stamp of the first locked frame - the first frame's; None: never locked),
    ``stature_true_m`` (synthetic clips)."""
    out = {'stature_m': None, 'shape': None, 'shape_locked_after_s': None,
           'stature_true_m': None if scene is None else float(scene.stature)}
    if shapes:
        shapes = sorted(shapes)
        out['shape'], out['stature_m'] = shapes[-1][1], shapes[-1][2]
        locked = [t for t, state, _ in shapes if state == 'locked']
        if locked and received:
            out['shape_locked_after_s'] = locked[0] - min(received)
    return out


def refit_capture(mcap_path, out_dir, gt):
    """``mirror-pose fit`` of a capture (its observations, the live calibration's camera),
    scored against ground truth (frames in capture order = annotation order): keys
    ``refit_mpjpe_mm``, ``refit_pa_mpjpe_mm``, ``refit_mrpe_mm``, ``refit_mrpe_scaled_mm``,
    ``refit_frames`` (frames fitted), ``refit_dir``."""
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.io.capture import capture_to_annotations
    from mirror_pose_ros.io.results import read_json
    from mirror_pose_ros.offline import FitOptions, fit_folder

    out = Path(out_dir)
    cap = capture_to_annotations(mcap_path, out / 'annots')
    fit_folder(cap['folder'], out, load_body_model(), FitOptions(), progress=False)
    pred, idx = [], []
    for i in range(len(cap['stamps'])):
        path = out / 'keypoints3d' / f'{i:06d}.json'
        if path.is_file():
            pred.append(np.asarray(read_json(path)[0]['keypoints3d'])[:, :3])
            idx.append(i)
    if not pred:
        return {'refit_mpjpe_mm': None, 'refit_pa_mpjpe_mm': None, 'refit_mrpe_mm': None,
                'refit_mrpe_scaled_mm': None, 'refit_frames': 0, 'refit_dir': str(out)}
    pred, truth = np.stack(pred), gt['kp3d'][idx]
    return {'refit_mpjpe_mm': float(metrics.mpjpe(pred, truth).mean()),
            'refit_pa_mpjpe_mm': float(metrics.pa_mpjpe(pred, truth).mean()),
            'refit_mrpe_mm': float(metrics.mrpe(pred, truth).mean()),
            'refit_mrpe_scaled_mm': float(metrics.scale_aligned_mrpe(pred, truth).mean()),
            'refit_frames': len(idx), 'refit_dir': str(out)}


def offline_reference(scene):
    """The bench's reflect-seq figures on one scene (vanishing-point normal prior), keys
    ``offline_mpjpe_mm``, ``offline_pa_mpjpe_mm``, ``offline_mrpe_mm``,
    ``offline_mrpe_scaled_mm``."""
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.eval import bench, metrics

    results, _ = bench.run_method(load_body_model(), scene, 'reflect-seq',
                                  bench.normal_prior_for(scene, 'vp'))
    ok = [i for i, r in enumerate(results) if r is not None]
    pred = np.stack([results[i].keypoints for i in ok])
    truth = scene.kp3d[ok]
    return {'offline_mpjpe_mm': float(metrics.mpjpe(pred, truth).mean()),
            'offline_pa_mpjpe_mm': float(metrics.pa_mpjpe(pred, truth).mean()),
            'offline_mrpe_mm': float(metrics.mrpe(pred, truth).mean()),
            'offline_mrpe_scaled_mm': float(metrics.scale_aligned_mrpe(pred, truth).mean())}


def _rate(times):
    """Events per second over the span of the given times (None for fewer than 2)."""
    if len(times) < 2 or max(times) <= min(times):
        return None
    return (len(times) - 1) / (max(times) - min(times))


def _percentile(values, q):
    return float(np.percentile(values, q)) if values else None


def observation_stamps(path):
    """Header stamps (s) of the recorded observations, in order."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=['/observation']):
            out.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
    return out


def mcap_counts(path):
    """Messages per topic of an MCAP file (read back with the mcap-ros2 decoder)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts = {}
    if not Path(path).is_file():
        return counts
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, _ in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def format_report(r):
    def f(x, unit='', fmt='{:.1f}'):
        return 'n/a' if x is None else fmt.format(x) + unit
    return '\n'.join([
        f'frames in/out: {r["frames_in"]}/{r["frames_out"]}   output rate '
        f'{f(r["output_fps"], " fps")}   latency p50 {f(r["latency_p50_ms"], " ms")}, '
        f'p99 {f(r["latency_p99_ms"], " ms")}',
        f'steady state (frames from 1 s on): {r.get("frames_out_steady", 0)} out, '
        f'{f(r.get("output_fps_steady"), " fps")}, latency p50 '
        f'{f(r.get("latency_p50_ms_steady"), " ms")}, p99 '
        f'{f(r.get("latency_p99_ms_steady"), " ms")}',
        f'accuracy: MPJPE {f(r["mpjpe_mm"], " mm")}, PA-MPJPE '
        f'{f(r.get("pa_mpjpe_mm"), " mm")}, MRPE {f(r["mrpe_mm"], " mm")} (scale-aligned '
        f'{f(r["mrpe_scaled_mm"], " mm")}), normal {f(r["normal_err_deg"], " deg", "{:.2f}")}'
        f', focal {f(r["focal_err_pct"], " %", "{:.2f}")}',
        *([f'offline (the bench\'s reflect-seq on this clip): MPJPE '
           f'{f(r["offline_mpjpe_mm"], " mm")}, PA-MPJPE {f(r["offline_pa_mpjpe_mm"], " mm")}'
           f', MRPE {f(r.get("offline_mrpe_mm"), " mm")} (scale-aligned '
           f'{f(r["offline_mrpe_scaled_mm"], " mm")})']
          if 'offline_mpjpe_mm' in r else []),
        *([f'refit of the capture (mirror-pose fit capture.mcap): MPJPE '
           f'{f(r["refit_mpjpe_mm"], " mm")}, PA-MPJPE {f(r["refit_pa_mpjpe_mm"], " mm")}, '
           f'MRPE {f(r["refit_mrpe_mm"], " mm")} (scale-aligned '
           f'{f(r["refit_mrpe_scaled_mm"], " mm")})'] if 'refit_mpjpe_mm' in r else []),
        *([f'shape: {r["shape"]}'
           + ('' if r.get('shape_locked_after_s') is None else
              f' from {r["shape_locked_after_s"]:.2f} s in')
           + f', stature {r["stature_m"]:.3f} m'
           + ('' if r.get('stature_true_m') is None else
              f' (true {r["stature_true_m"]:.3f} m)')] if r.get('stature_m') else []),
        f'MCAP: {r["mcap"]}',
        '  ' + ', '.join(f'{k}: {v}' for k, v in sorted(r['mcap_messages'].items()))])

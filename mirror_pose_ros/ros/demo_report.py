"""The demo's report: accuracy against ground truth, rates and latencies, the offline
references (the bench's reflect-seq on the clip, the refit of the capture), and its text."""

from pathlib import Path

import numpy as np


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
    ``offline_mrpe_scaled_mm``; and ``offline_passes_mpjpe_mm``,
    ``offline_passes_pa_mpjpe_mm``: its passes' fits before the smoothing (what a causal
    stream can be held to: the smoothing looks ahead)."""
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.eval import bench, metrics

    model, prior = load_body_model(), bench.normal_prior_for(scene, 'vp')
    out, passes = {}, []
    smoothed, _ = bench.run_method(model, scene, 'reflect-seq', prior, passes=passes)
    for key, results in (('offline', smoothed), ('offline_passes', passes)):
        ok = [i for i, r in enumerate(results) if r is not None]
        pred = np.stack([results[i].keypoints for i in ok])
        truth = scene.kp3d[ok]
        out[f'{key}_mpjpe_mm'] = float(metrics.mpjpe(pred, truth).mean())
        out[f'{key}_pa_mpjpe_mm'] = float(metrics.pa_mpjpe(pred, truth).mean())
        if key == 'offline':
            out['offline_mrpe_mm'] = float(metrics.mrpe(pred, truth).mean())
            out['offline_mrpe_scaled_mm'] = float(
                metrics.scale_aligned_mrpe(pred, truth).mean())
    return out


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
    """The demo's report as the lines it prints."""
    def f(x, unit='', fmt='{:.1f}'):
        return 'n/a' if x is None else fmt.format(x) + unit
    d = r.get('detector')
    return '\n'.join([
        *([f'detector: frames in/out {d.get("frames_in")}/{d.get("frames_out")}, dropped '
           f'{d.get("dropped")} (newest frame first), {d.get("detect_ms_p50")} ms p50 / '
           f'{d.get("detect_ms_p99")} ms p99 a frame'] if d else []),
        f'frames in/out: {r["frames_in"]}/{r["frames_out"]}   output rate '
        f'{f(r["output_fps"], " fps")}   latency p50 {f(r["latency_p50_ms"], " ms")}, '
        f'p99 {f(r["latency_p99_ms"], " ms")}',
        f'steady state (frames from 1 s on): {r.get("frames_out_steady", 0)} out, '
        f'{f(r.get("output_fps_steady"), " fps")}, latency p50 '
        f'{f(r.get("latency_p50_ms_steady"), " ms")}, p99 '
        f'{f(r.get("latency_p99_ms_steady"), " ms")}',
        *([f'from 0.5 s on: {r["frames_out_half"]} out, latency p99 '
           f'{f(r.get("latency_p99_ms_half"), " ms")}'] if 'frames_out_half' in r else []),
        f'accuracy: MPJPE {f(r["mpjpe_mm"], " mm")}, PA-MPJPE '
        f'{f(r.get("pa_mpjpe_mm"), " mm")}, MRPE {f(r["mrpe_mm"], " mm")} (scale-aligned '
        f'{f(r["mrpe_scaled_mm"], " mm")}), normal {f(r["normal_err_deg"], " deg", "{:.2f}")}'
        f', focal {f(r["focal_err_pct"], " %", "{:.2f}")}',
        *([f'offline (the bench\'s reflect-seq on this clip): MPJPE '
           f'{f(r["offline_mpjpe_mm"], " mm")}, PA-MPJPE {f(r["offline_pa_mpjpe_mm"], " mm")}'
           f', MRPE {f(r.get("offline_mrpe_mm"), " mm")} (scale-aligned '
           f'{f(r["offline_mrpe_scaled_mm"], " mm")}); before its smoothing MPJPE '
           f'{f(r.get("offline_passes_mpjpe_mm"), " mm")}, PA-MPJPE '
           f'{f(r.get("offline_passes_pa_mpjpe_mm"), " mm")}']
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

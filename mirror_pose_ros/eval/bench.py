"""``mirror-pose bench``: every formulation on the same synthetic frames, against ground
truth, as an ablation table like Fang et al.'s (Table 2)."""

import logging
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.eval import metrics
from mirror_pose_ros.fitting.fitter import MirrorFitter, observations_from_scene
from mirror_pose_ros.geometry.intrinsics import normal_from_vp
from mirror_pose_ros.geometry.vanishing import estimate_vanishing_point, mirror_correspondences
from mirror_pose_ros.synth.scene import make_scenes
from mirror_pose_ros.types import Camera

LOG = logging.getLogger(__name__)
ROWS = ('single', 'paper-nosym', 'paper-nonormal', 'paper', 'reflect-frame', 'reflect-seq',
        'reflect-seq-height')


@dataclass
class BenchConfig:
    """What the bench runs: scenes (seed, sequences, frames, noise), the normal prior and
    the rows."""
    seed: int = 0
    sequences: int = 4
    frames: int = 30
    noise: float = 1.0          # multiple of the default detector noise (5 px at 1080p)
    normal: str = 'vp'          # normal prior: gt, vp (vanishing point) or none
    methods: tuple = ROWS
    threads: int = 1            # torch threads (1 is fastest for per-frame fitting here)
    auto_focal: bool = True     # run the annotation-free focal estimate (~20 s a scene)

    @staticmethod
    def quick(seed=0):
        """A small configuration (2 sequences x 8 frames) for tests."""
        return BenchConfig(seed=seed, sequences=2, frames=8, auto_focal=False)


def normal_prior_for(scene, mode):
    """The mirror normal a method may use: ground truth, from vanishing points, or none."""
    if mode == 'gt':
        return scene.plane_normal
    if mode == 'none':
        return None
    if mode != 'vp':
        raise ValueError(f'--normal must be gt, vp or none, got {mode!r}')
    # The same calibration `mirror-pose fit` runs, so both see the same prior.
    from mirror_pose_ros.geometry.calibration import calibrate
    from mirror_pose_ros.io.annotations import Frame, Person
    frames = [Frame(name=f'{t:06d}', path='', image_size=scene.image_size,
                    people=[Person(scene.kp2d[t], 0), Person(scene.mirror_kp2d[t], 1)])
              for t in range(scene.frames)]
    return calibrate(frames, scene.image_size, K=scene.K).normal


def _method_of(row):
    return 'reflect' if row.startswith('reflect') else row


def run_method(model, scene, row, normal_prior, smooth=None, passes=None):
    """Fit one scene with one bench row. Returns (results, seconds). ``smooth``: the
    sequence rows' smoothing (default: config ``sequence_smooth``; False: the passes'
    fits); ``passes``: a list filled with the fits before the smoothing (fit_sequence's)."""
    height = scene.stature if row == 'reflect-seq-height' else None
    fitter = MirrorFitter(model, Camera(scene.K), _method_of(row), normal_prior=normal_prior,
                          height=height)
    obs = observations_from_scene(scene)
    t0 = time.perf_counter()
    results = fitter.fit_sequence(obs, independent=not row.startswith('reflect-seq'),
                                  smooth=smooth, passes=passes)
    return results, time.perf_counter() - t0


def summarize(row, per_scene):
    """Metrics of one row over all scenes: per_scene = [(scene, results, seconds)]."""
    errs = {k: [] for k in ('mpjpe', 'pa', 'n', 'mrpe', 'mrpe_s', 'reproj')}
    normals, frames, seconds, skipped, warm_ms, cold_ms = [], 0, 0.0, 0, [], []
    for scene, results, secs in per_scene:
        ok = [i for i, r in enumerate(results) if r is not None]
        skipped += len(results) - len(ok)
        seconds += secs
        frames += len(results)
        warm_ms += [r.time_ms for r in results[1:] if r is not None]
        if results and results[0] is not None:
            cold_ms.append(results[0].time_ms)
        if not ok:
            continue
        pred = np.stack([results[i].keypoints for i in ok])
        gt = scene.kp3d[ok]
        errs['mpjpe'].append(metrics.mpjpe(pred, gt))
        errs['pa'].append(metrics.pa_mpjpe(pred, gt))
        errs['n'].append(metrics.n_mpjpe(pred, gt))  # one scale per sequence
        errs['mrpe'].append(metrics.mrpe(pred, gt))
        errs['mrpe_s'].append(metrics.scale_aligned_mrpe(pred, gt))  # one scale per sequence
        errs['reproj'].append([results[i].reproj_px_real for i in ok])
        if results[ok[0]].plane_normal is not None:
            normals += [metrics.normal_angle_deg(results[i].plane_normal, scene.plane_normal)
                        for i in ok]

    def mean(key):
        return float(np.mean(np.concatenate(errs[key]))) if errs[key] else float('nan')

    return {'method': row, 'frames': frames, 'frames_skipped': skipped,
            'mpjpe_mm': mean('mpjpe'), 'pa_mpjpe_mm': mean('pa'), 'n_mpjpe_mm': mean('n'),
            'mrpe_mm': mean('mrpe'),
            'mrpe_scaled_mm': mean('mrpe_s'),
            'normal_err_deg': float(np.mean(normals)) if normals else None,
            'reproj_px': float(np.median(np.concatenate(errs['reproj']))) if errs['reproj']
            else float('nan'),
            'ms_per_frame': 1000.0 * seconds / max(frames, 1),
            # frames after each sequence's first (warm-started for the -seq rows)
            'ms_per_frame_after_first': float(np.mean(warm_ms)) if warm_ms else None,
            'ms_p50_after_first': float(np.median(warm_ms)) if warm_ms else None,
            'ms_p99_after_first': float(np.percentile(warm_ms, 99)) if warm_ms else None,
            # each sequence's first frame as kept: a cold start for the per-frame rows; with
            # a reverse pass (reflect-seq) often that pass's warm fit (tools/bench_fit.py
            # times the cold starts)
            'ms_first_frame': float(np.median(cold_ms)) if cold_ms else None}


def run_bench(model, config, progress=None):
    """Run the bench. Returns {'config': ..., 'rows': [...], 'scenes': [...]}."""
    if config.threads:
        torch.set_num_threads(config.threads)
    scenes = make_scenes(model, config.seed, sequences=config.sequences, frames=config.frames,
                         noise_scale=config.noise)
    priors = {s.name: normal_prior_for(s, config.normal) for s in scenes}
    rows = []
    for row in config.methods:
        if row not in ROWS:
            raise ValueError(f'unknown bench row {row!r}; choose from {ROWS}')
        per_scene = []
        for scene in scenes:
            results, secs = run_method(model, scene, row, priors[scene.name])
            per_scene.append((scene, results, secs))
            if progress:
                progress(row, scene)
        rows.append(summarize(row, per_scene))
    cfg = asdict(config)
    cfg['methods'] = list(config.methods)
    prior_err = [metrics.normal_angle_deg(priors[s.name], s.plane_normal)
                 for s in scenes if priors[s.name] is not None]
    return {'config': cfg, 'rows': rows,
            'calibration': run_calibration_bench(scenes, config.seed,
                                                 model if config.auto_focal else None),
            'normal_prior_err_deg': float(np.mean(prior_err)) if prior_err else None,
            'scenes': [{'name': s.name, 'motion': s.motion, 'focal_px': float(s.K[0, 0]),
                        'stature_m': s.stature, 'frames': s.frames} for s in scenes]}


def format_table(report):
    """The ablation table as text."""
    def f(x, fmt='{:8.1f}'):
        return '     n/a' if x is None or (isinstance(x, float) and np.isnan(x)) else \
            fmt.format(x)
    lines = [f'{"method":<20}{"frames":>7}{"MPJPE":>8}{"PA-MPJPE":>9}{"N-MPJPE":>8}{"MRPE":>8}'
             f'{"MRPE-s":>8}{"normal":>8}{"reproj":>8}{"ms/frame":>9}{"warm ms":>9}'
             f'{"p50":>7}{"p99":>7}{"first":>7}',
             f'{"":<20}{"":>7}{"mm":>8}{"mm":>9}{"mm":>8}{"mm":>8}{"mm":>8}{"deg":>8}{"px":>8}'
             f'{"":>9}{"mean":>9}{"ms":>7}{"ms":>7}{"ms":>7}']
    for r in report['rows']:
        lines.append(f'{r["method"]:<20}{r["frames"]:>7d}{f(r["mpjpe_mm"])}'
                     f'{f(r["pa_mpjpe_mm"], "{:9.1f}")}{f(r["n_mpjpe_mm"])}{f(r["mrpe_mm"])}'
                     f'{f(r["mrpe_scaled_mm"])}{f(r["normal_err_deg"], "{:8.2f}")}'
                     f'{f(r["reproj_px"])}{f(r["ms_per_frame"], "{:9.1f}")}'
                     f'{f(r["ms_per_frame_after_first"], "{:9.1f}")}'
                     f'{f(r.get("ms_p50_after_first"), "{:7.1f}")}'
                     f'{f(r.get("ms_p99_after_first"), "{:7.1f}")}'
                     f'{f(r.get("ms_first_frame"), "{:7.1f}")}')
    return '\n'.join(lines)


def _auto_focal(model, scene):
    from mirror_pose_ros.fitting.focal import focal_by_fit

    def estimate(pairs, v0):
        return focal_by_fit(model, observations_from_scene(scene), v0)[0]
    return estimate


def run_calibration_bench(scenes, seed=0, model=None):
    """Calibration accuracy over scenes: normal error with true / estimated K, focal error
    from one mirror-edge direction and annotation-free, role assignment accuracy."""
    from mirror_pose_ros.geometry import intrinsics as intr
    from mirror_pose_ros.geometry.calibration import calibrate
    from mirror_pose_ros.geometry.roles import assign_roles_sequence
    from mirror_pose_ros.io.annotations import Frame, Person

    rng = np.random.default_rng(seed)
    gt_k, est_k, f_edges, f_auto, auto_fail, roles_ok, roles_n = [], [], [], [], 0, 0, 0
    per_scene = []
    for s in scenes:
        a, b, w = mirror_correspondences(s.kp2d, s.mirror_kp2d, kpfmt.FLIP['body25'])
        vp = estimate_vanishing_point(a, b, w)
        n_gt_k = intr.normal_from_vp(vp.v, s.K)
        gt_k.append(metrics.normal_angle_deg(n_gt_k, s.plane_normal))
        centre = (s.image_size[0] / 2, s.image_size[1] / 2)
        row = {'scene': s.name, 'normal_err_deg_gtK': gt_k[-1]}
        try:
            v1 = estimate_vanishing_point(s.mirror_edges['parallel'][:, 0],
                                          s.mirror_edges['parallel'][:, 1]).v
            f = intr.focal_from_orthogonal_vps(vp.v, v1, centre)
            f_edges.append(100 * abs(f - s.K[0, 0]) / s.K[0, 0])
            est_k.append(metrics.normal_angle_deg(
                intr.normal_from_vp(vp.v, intr.intrinsics_from_focal(f, centre)),
                s.plane_normal))
            row.update(focal_err_pct_edges=f_edges[-1], normal_err_deg_estK=est_k[-1])
        except (ValueError, intr.DegenerateGeometry) as exc:
            row['edges_error'] = str(exc)
        frames = [Frame(name=f'{t:06d}', path='', image_size=s.image_size,
                        people=[Person(s.kp2d[t], 0), Person(s.mirror_kp2d[t], 1)])
                  for t in range(s.frames)]
        cal = calibrate(frames, s.image_size, edges={},
                        auto_focal=None if model is None else _auto_focal(model, s))
        if cal.focal_px is not None:
            f_auto.append(100 * abs(cal.focal_px - s.K[0, 0]) / s.K[0, 0])
            row['focal_err_pct_auto'] = f_auto[-1]
        else:
            auto_fail += 1
            row['auto_error'] = cal.errors[-1]['reason'] if cal.errors else 'no focal'
        # Roles: people shuffled, no IDs, a left/right limb swap in every third frame.
        frames_people, truth = [], []
        for t in range(s.frames):
            real, mirror = s.kp2d[t].copy(), s.mirror_kp2d[t].copy()
            if t % 3 == 0:
                kp = real if t % 2 else mirror
                part = rng.choice(['wrist', 'elbow', 'knee', 'ankle'])
                i, j = kpfmt.BODY25.index('left_' + part), kpfmt.BODY25.index('right_' + part)
                kp[[i, j]] = kp[[j, i]]
            order = rng.permutation(2)
            frames_people.append([[real, mirror][k] for k in order])
            truth.append(order)
        assigned, _ = assign_roles_sequence(frames_people)
        for order, r in zip(truth, assigned):
            roles_n += 1
            roles_ok += int(len(r) == 1 and order[r[0].real] == 0 and order[r[0].mirror] == 1
                            and not r[0].mirror_relabelled)
        per_scene.append(row)

    def med(x):
        return float(np.median(x)) if x else None

    def spread(x):
        return [float(np.min(x)), float(np.percentile(x, 25)), float(np.percentile(x, 75)),
                float(np.max(x))] if x else None

    return {'normal_err_deg_gtK_median': med(gt_k), 'normal_err_deg_estK_median': med(est_k),
            'focal_err_pct_edges_median': med(f_edges), 'focal_err_pct_auto_median': med(f_auto),
            'role_accuracy': roles_ok / max(roles_n, 1),
            'spread_min_q1_q3_max': {'normal_err_deg_gtK': spread(gt_k),
                                     'normal_err_deg_estK': spread(est_k),
                                     'focal_err_pct_edges': spread(f_edges),
                                     'focal_err_pct_auto': spread(f_auto)},
            'focal_auto_failures': auto_fail, 'scenes': per_scene}


def format_calibration(cal):
    """The calibration table as text."""
    def f(x, unit):
        return 'n/a' if x is None else f'{x:.2f}{unit}'
    sp = cal['spread_min_q1_q3_max']

    def s(key):
        return '' if sp[key] is None else ' (min/q1/q3/max ' + '/'.join(
            f'{v:.2f}' for v in sp[key]) + ')'
    return '\n'.join([
        'calibration (medians over scenes):',
        f'  normal error, true K:          {f(cal["normal_err_deg_gtK_median"], " deg")}'
        f'{s("normal_err_deg_gtK")}',
        f'  normal error, K from edges:    {f(cal["normal_err_deg_estK_median"], " deg")}'
        f'{s("normal_err_deg_estK")}',
        f'  focal error, one edge dir.:    {f(cal["focal_err_pct_edges_median"], " %")}'
        f'{s("focal_err_pct_edges")}',
        f'  focal error, annotation-free:  {f(cal["focal_err_pct_auto_median"], " %")}'
        f'{s("focal_err_pct_auto")}; refused on {cal["focal_auto_failures"]} of '
        f'{len(cal["scenes"])} scenes',
        f'  role assignment accuracy:      {100 * cal["role_accuracy"]:.1f} %'])


def run_focal_sweep(model, scenes, scales=(0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3), normal='vp'):
    """reflect-seq accuracy when the focal length is off by a factor (Fang et al. report
    < 5% pose change within +-10%). Returns a list of rows, one per scale."""
    rows = []
    for scale in scales:
        per_scene = []
        for s in scenes:
            K = s.K.copy()
            K[0, 0] *= scale
            K[1, 1] *= scale
            prior = normal_prior_for(s, normal)
            if prior is not None and normal == 'vp':  # the normal follows the wrong K
                a, b, w = mirror_correspondences(s.kp2d, s.mirror_kp2d, kpfmt.FLIP['body25'])
                prior = normal_from_vp(estimate_vanishing_point(a, b, w).v, K)
            fitter = MirrorFitter(model, Camera(K), 'reflect', normal_prior=prior)
            t0 = time.perf_counter()
            results = fitter.fit_sequence(observations_from_scene(s))
            per_scene.append((s, results, time.perf_counter() - t0))
        row = summarize('reflect-seq', per_scene)
        row['focal_scale'] = scale
        rows.append(row)
    return rows


def format_focal_sweep(rows):
    """The focal sweep as text."""
    base = next((r for r in rows if abs(r['focal_scale'] - 1.0) < 1e-9), rows[0])
    lines = ['focal sweep (reflect-seq, focal scaled):',
             f'{"scale":>7}{"MPJPE":>8}{"change":>8}{"PA-MPJPE":>9}{"MRPE-s":>8}{"normal":>8}']
    for r in rows:
        change = 100.0 * (r['mpjpe_mm'] - base['mpjpe_mm']) / base['mpjpe_mm']
        lines.append(f'{r["focal_scale"]:>7.2f}{r["mpjpe_mm"]:>8.1f}{change:>7.1f}%'
                     f'{r["pa_mpjpe_mm"]:>9.1f}{r["mrpe_scaled_mm"]:>8.1f}'
                     f'{r["normal_err_deg"]:>8.2f}')
    return '\n'.join(lines)


def plot_focal_sweep(rows, path, size=(640, 400)):
    """A PNG line plot of MPJPE and PA-MPJPE against the focal scale (OpenCV)."""
    import cv2

    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 60, 20, 30, 50
    xs = np.array([r['focal_scale'] for r in rows])
    series = {'MPJPE': ([r['mpjpe_mm'] for r in rows], (200, 60, 20)),
              'PA-MPJPE': ([r['pa_mpjpe_mm'] for r in rows], (40, 140, 40))}
    ymax = max(max(v) for v, _ in series.values()) * 1.15

    def px(x, y):
        u = left + (x - xs.min()) / max(np.ptp(xs), 1e-9) * (w - left - right)
        return int(u), int(h - bottom - y / ymax * (h - top - bottom))
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    for x in xs:
        cv2.putText(img, f'{x:.1f}', (px(x, 0)[0] - 12, h - bottom + 20),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1)
    for k in range(5):
        y = ymax * k / 4
        cv2.putText(img, f'{y:.0f}', (8, px(xs.min(), y)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, (0, 0, 0), 1)
    for i, (name, (vals, colour)) in enumerate(series.items()):
        pts = [px(x, y) for x, y in zip(xs, vals)]
        for p, q in zip(pts, pts[1:]):
            cv2.line(img, p, q, colour, 2)
        for p in pts:
            cv2.circle(img, p, 4, colour, -1)
        cv2.putText(img, name, (left + 10 + 120 * i, top - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    colour, 1)
    cv2.putText(img, 'focal scale', (w // 2 - 40, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (0, 0, 0), 1)
    cv2.putText(img, 'mm', (8, top - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    if not cv2.imwrite(str(path), img):
        raise OSError(f'could not write {path}')
    return path

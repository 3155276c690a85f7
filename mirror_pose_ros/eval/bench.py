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
from mirror_pose_ros.fitting.init import normal_from_vanishing_point
from mirror_pose_ros.geometry.vanishing import estimate_vanishing_point, mirror_correspondences
from mirror_pose_ros.synth.scene import make_scenes
from mirror_pose_ros.types import Camera

LOG = logging.getLogger(__name__)
ROWS = ('single', 'paper-nosym', 'paper-nonormal', 'paper', 'reflect-frame', 'reflect-seq',
        'reflect-seq-height')


@dataclass
class BenchConfig:
    seed: int = 0
    sequences: int = 4
    frames: int = 30
    noise: float = 1.0          # multiple of the default detector noise (5 px at 1080p)
    normal: str = 'vp'          # normal prior: gt, vp (vanishing point) or none
    methods: tuple = ROWS
    threads: int = 0

    @staticmethod
    def quick(seed=0):
        return BenchConfig(seed=seed, sequences=2, frames=8)


def normal_prior_for(scene, mode):
    """The mirror normal a method may use: ground truth, from vanishing points, or none."""
    if mode == 'gt':
        return scene.plane_normal
    if mode == 'none':
        return None
    if mode != 'vp':
        raise ValueError(f'--normal must be gt, vp or none, got {mode!r}')
    a, b, w = mirror_correspondences(scene.kp2d, scene.mirror_kp2d, kpfmt.FLIP['body25'])
    vp = estimate_vanishing_point(a, b, w)
    return normal_from_vanishing_point(vp.v, scene.K)


def _method_of(row):
    return 'reflect' if row.startswith('reflect') else row


def run_method(model, scene, row, normal_prior):
    """Fit one scene with one bench row. Returns (results, seconds)."""
    height = scene.stature if row == 'reflect-seq-height' else None
    fitter = MirrorFitter(model, Camera(scene.K), _method_of(row), normal_prior=normal_prior,
                          height=height)
    obs = observations_from_scene(scene)
    t0 = time.perf_counter()
    results = fitter.fit_sequence(obs, independent=not row.startswith('reflect-seq'))
    return results, time.perf_counter() - t0


def summarize(row, per_scene):
    """Metrics of one row over all scenes: per_scene = [(scene, results, seconds)]."""
    errs = {k: [] for k in ('mpjpe', 'pa', 'mrpe', 'mrpe_s', 'reproj')}
    normals, frames, seconds, skipped = [], 0, 0.0, 0
    for scene, results, secs in per_scene:
        ok = [i for i, r in enumerate(results) if r is not None]
        skipped += len(results) - len(ok)
        seconds += secs
        frames += len(results)
        if not ok:
            continue
        pred = np.stack([results[i].keypoints for i in ok])
        gt = scene.kp3d[ok]
        errs['mpjpe'].append(metrics.mpjpe(pred, gt))
        errs['pa'].append(metrics.pa_mpjpe(pred, gt))
        errs['mrpe'].append(metrics.mrpe(pred, gt))
        errs['mrpe_s'].append(metrics.scale_aligned_mrpe(pred, gt))  # one scale per sequence
        errs['reproj'].append([results[i].reproj_px_real for i in ok])
        if results[ok[0]].plane_normal is not None:
            normals += [metrics.normal_angle_deg(results[i].plane_normal, scene.plane_normal)
                        for i in ok]

    def mean(key):
        return float(np.mean(np.concatenate(errs[key]))) if errs[key] else float('nan')

    return {'method': row, 'frames': frames, 'frames_skipped': skipped,
            'mpjpe_mm': mean('mpjpe'), 'pa_mpjpe_mm': mean('pa'), 'mrpe_mm': mean('mrpe'),
            'mrpe_scaled_mm': mean('mrpe_s'),
            'normal_err_deg': float(np.mean(normals)) if normals else None,
            'reproj_px': float(np.median(np.concatenate(errs['reproj']))) if errs['reproj']
            else float('nan'),
            'ms_per_frame': 1000.0 * seconds / max(frames, 1)}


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
            'normal_prior_err_deg': float(np.mean(prior_err)) if prior_err else None,
            'scenes': [{'name': s.name, 'motion': s.motion, 'focal_px': float(s.K[0, 0]),
                        'stature_m': s.stature, 'frames': s.frames} for s in scenes]}


def format_table(report):
    """The ablation table as text."""
    def f(x, fmt='{:8.1f}'):
        return '     n/a' if x is None or (isinstance(x, float) and np.isnan(x)) else \
            fmt.format(x)
    lines = [f'{"method":<20}{"frames":>7}{"MPJPE":>8}{"PA-MPJPE":>9}{"MRPE":>8}'
             f'{"MRPE-s":>8}{"normal":>8}{"reproj":>8}{"ms/frame":>9}',
             f'{"":<20}{"":>7}{"mm":>8}{"mm":>9}{"mm":>8}{"mm":>8}{"deg":>8}{"px":>8}{"":>9}']
    for r in report['rows']:
        lines.append(f'{r["method"]:<20}{r["frames"]:>7d}{f(r["mpjpe_mm"])}'
                     f'{f(r["pa_mpjpe_mm"], "{:9.1f}")}{f(r["mrpe_mm"])}'
                     f'{f(r["mrpe_scaled_mm"])}{f(r["normal_err_deg"], "{:8.2f}")}'
                     f'{f(r["reproj_px"])}{f(r["ms_per_frame"], "{:9.1f}")}')
    return '\n'.join(lines)

#!/usr/bin/env python3
"""Fitting speed and accuracy, optionally side by side with another commit in one sitting.

On synthetic clips (one per seed, `--frames` long, fast motions by default) it measures:
  * offline: `fit_folder` (what `mirror-pose fit` runs: shape pass, forward and reverse
    passes, files written), frames/s of the fit loop and of the whole call, and MPJPE /
    PA-MPJPE / N-MPJPE against ground truth;
  * live-like: the clip fitted frame by frame, each warm-started from the last (what the
    pose_fitting node does): ms per warm frame p50 / p99;
  * cold starts: every 5th frame fitted from nothing, ms median / p90.

    python tools/bench_fit.py                       # this tree
    python tools/bench_fit.py --against HEAD~1      # and another commit, alternating

`--pixels` fits detector output instead: each clip is rendered (the body model and its
reflection over a tiled floor), written to .mp4 and run through `mirror-pose detect`'s
BlazePose backend once, by this tree; both trees then fit the same annotations (the true
focal given), and are scored against the clip's true 3D keypoints on the frames they
fitted. The warm and cold timings are then on the detected keypoints too.

    python tools/bench_fit.py --pixels --against 85cf1d1 --frames 300 --seeds 0 1 2

`--against REV` checks REV out in a temporary git worktree and runs this same script on it
(PYTHONPATH set to it) before and after this tree's run, so both see the same load; the
table gives both and the ratio. This machine is shared and noisy: compare ratios from one
sitting, not figures from different days.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MOTIONS = ('jumping_jack', 'squat', 'torso_twist', 'bending')


def measure(args):
    """The figures of the mirror_pose_ros on sys.path, as a dict."""
    import torch

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.fitting.fitter import MirrorFitter, observations_from_scene
    from mirror_pose_ros.offline import fit_folder, FitOptions
    from mirror_pose_ros.synth.scene import make_scene
    from mirror_pose_ros.synth.write import write_scene
    from mirror_pose_ros.types import Camera

    torch.set_num_threads(1)
    model = load_body_model()
    out = {'fps_loop': [], 'fps_whole': [], 'mpjpe': [], 'pa': [], 'n': [], 'warm_ms': [],
           'cold_ms': [], 'fitted': []}
    for k, seed in enumerate(args.seeds):
        with tempfile.TemporaryDirectory() as tmp:
            if args.clips:  # detector output (--pixels): the annotations and the truth
                clip = os.path.join(args.clips, f'clip{seed}')
                truth = np.load(os.path.join(clip, 'truth.npz'))
                K, kp3d, normal = truth['K'], truth['kp3d'], truth['plane_normal']
                annots = os.path.join(clip, 'annots')
                opts = FitOptions(K=K)
            else:
                scene = make_scene(model, np.random.default_rng(seed), frames=args.frames,
                                   motion=MOTIONS[k % len(MOTIONS)])
                K, kp3d, normal = scene.K, scene.kp3d, scene.plane_normal
                annots = write_scene(scene, f'{tmp}/clip')
                opts = FitOptions()
            if args.workers > 1:
                opts.workers = args.workers
            t0 = time.perf_counter()
            summary = fit_folder(annots, f'{tmp}/run', model, opts, progress=False)
            total = time.perf_counter() - t0
            kp = np.full((len(kp3d), 25, 3), np.nan)
            for t in range(len(kp3d)):
                path = f'{tmp}/run/keypoints3d/{t:06d}.json'
                if os.path.exists(path):
                    kp[t] = np.array(json.load(open(path))[0]['keypoints3d'])[:, :3]
        ok = np.isfinite(kp).all((1, 2))
        out['fitted'].append(float(ok.mean()))
        out['fps_loop'].append(summary['fps'])
        out['fps_whole'].append(len(kp3d) / total)
        out['mpjpe'].append(float(metrics.mpjpe(kp[ok], kp3d[ok]).mean()))
        out['pa'].append(float(metrics.pa_mpjpe(kp[ok], kp3d[ok]).mean()))
        out['n'].append(float(metrics.n_mpjpe(kp[ok], kp3d[ok]).mean()))
        obs = observations_of(annots) if args.clips else observations_from_scene(scene)
        fitter = MirrorFitter(model, Camera(K), 'reflect', normal_prior=normal)
        fitter.fit_frame(obs[0])  # (warm-up: caches, first calls)
        fitter.reset()
        for i, o in enumerate(obs):
            t = time.perf_counter()
            try:
                fitter.fit_frame(o, fitter.previous_state)
            except ValueError:  # (a frame too broken to fit: the stream restarts)
                fitter.previous_state = None
                continue
            if i:
                out['warm_ms'].append(1000 * (time.perf_counter() - t))
        for o in obs[::5]:
            fitter.reset()
            t = time.perf_counter()
            try:
                fitter.fit_frame(o)
            except ValueError:
                continue
            out['cold_ms'].append(1000 * (time.perf_counter() - t))
    return {'fitted': float(np.mean(out['fitted'])),
            'fps_loop': float(np.mean(out['fps_loop'])),
            'fps_whole': float(np.mean(out['fps_whole'])),
            'mpjpe_mm': float(np.mean(out['mpjpe'])), 'pa_mpjpe_mm': float(np.mean(out['pa'])),
            'n_mpjpe_mm': float(np.mean(out['n'])),
            'warm_p50_ms': float(np.median(out['warm_ms'])),
            'warm_p99_ms': float(np.percentile(out['warm_ms'], 99)),
            'cold_p50_ms': float(np.median(out['cold_ms'])),
            'cold_p90_ms': float(np.percentile(out['cold_ms'], 90))}


def observations_of(annots):
    """A detected clip's Observations (person 0 the real one, 1 the reflection), frames
    without both left out."""
    from mirror_pose_ros.io.annotations import read_folder
    from mirror_pose_ros.types import Observation
    frames, _ = read_folder(annots)
    obs = []
    for t, fr in enumerate(frames):
        people = {p.person_id: p.keypoints for p in fr.people}
        if 0 in people and 1 in people:
            obs.append(Observation(real=people[0], mirror=people[1], image_size=fr.image_size,
                                   stamp=t / 30.0, frame=fr.name))
    return obs


def render_and_detect(args, folder):
    """--pixels: each seed's clip rendered, detected and paired into folder/clipSEED/annots
    (this tree's detector), with truth.npz (K, kp3d, plane_normal) beside it. Returns the
    seeds whose clips were paired in most frames (a reflection hidden behind its person,
    as the scenes sometimes have, is not detected: that clip is left out, and said)."""
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.detect import make_detector
    from mirror_pose_ros.detect.run import detect_clip
    from mirror_pose_ros.synth.render import render_scene, write_video
    from mirror_pose_ros.synth.scene import make_scene
    model = load_body_model()
    detector = make_detector('blazepose')
    kept = []
    for k, seed in enumerate(args.seeds):
        scene = make_scene(model, np.random.default_rng(seed), frames=args.frames,
                           motion=MOTIONS[k % len(MOTIONS)])
        clip = os.path.join(folder, f'clip{seed}')
        os.makedirs(clip)
        video = os.path.join(clip, 'clip.mp4')
        write_video(video, (img for _, img in render_scene(model, scene)), 30,
                    scene.image_size)
        det = detect_clip(video, clip, detector, progress=False)
        np.savez(os.path.join(clip, 'truth.npz'), K=scene.K, kp3d=scene.kp3d,
                 plane_normal=scene.plane_normal)
        ok = det['frames_paired'] >= 0.5 * det['frames']
        print(f'clip {seed}: {scene.motion}, {det["frames_paired"]}/{det["frames"]} frames '
              f'paired{"" if ok else ": left out"}', file=sys.stderr)
        if ok:
            kept.append(seed)
    return kept


ROWS = [('frames fitted', 'fitted', '{:.3f}'), ('fit loop, frames/s', 'fps_loop', '{:.1f}'),
        ('whole fit, frames/s', 'fps_whole', '{:.1f}'),
        ('warm frame p50, ms', 'warm_p50_ms', '{:.2f}'), ('warm frame p99, ms', 'warm_p99_ms',
                                                           '{:.2f}'),
        ('cold start p50, ms', 'cold_p50_ms', '{:.1f}'), ('cold start p90, ms', 'cold_p90_ms',
                                                           '{:.1f}'),
        ('MPJPE, mm', 'mpjpe_mm', '{:.2f}'), ('PA-MPJPE, mm', 'pa_mpjpe_mm', '{:.2f}'),
        ('N-MPJPE, mm', 'n_mpjpe_mm', '{:.2f}')]


def _run_tree(tree, args, json_path):
    """This script's --measure-only on the tree ``tree`` (its package first on the path)."""
    cmd = [sys.executable, os.path.abspath(__file__), '--measure-only', '--json', json_path,
           '--frames', str(args.frames), '--workers', str(args.workers), '--seeds',
           *map(str, args.seeds)] + (['--clips', args.clips] if args.clips else [])
    env = dict(os.environ, PYTHONPATH=tree)
    subprocess.run(cmd, check=True, cwd=tree, env=env)
    with open(json_path) as fh:
        return json.load(fh)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--frames', type=int, default=300)
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1])
    parser.add_argument('--workers', type=int, default=1,
                        help='fit_folder workers (2: the reverse pass in a second process)')
    parser.add_argument('--against', metavar='REV', default=None,
                        help='also run commit REV (a git worktree), before and after this tree')
    parser.add_argument('--json', default=None, help='write the figures here')
    parser.add_argument('--pixels', action='store_true', help='fit detector output: the '
                        'clips rendered and run through the BlazePose backend first')
    parser.add_argument('--measure-only', action='store_true', help=argparse.SUPPRESS)
    parser.add_argument('--clips', help=argparse.SUPPRESS)  # (--pixels' detected clips)
    args = parser.parse_args(argv)
    if args.pixels and not args.clips:
        with tempfile.TemporaryDirectory() as clips:
            args.seeds = render_and_detect(args, clips)
            if not args.seeds:
                print('no clip was paired: nothing to fit', file=sys.stderr)
                return 1
            args.clips = clips
            return main_with(args)
    return main_with(args)


def main_with(args):
    """main() once the clips are there."""
    if args.measure_only or args.against is None:
        figures = measure(args)
        if args.json:
            with open(args.json, 'w') as fh:
                json.dump(figures, fh)
        if not args.measure_only:
            for label, key, fmt in ROWS:
                print(f'{label:<22}{fmt.format(figures[key]):>10}')
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        tree = os.path.join(tmp, 'tree')
        subprocess.run(['git', '-C', ROOT, 'worktree', 'add', '--detach', tree, args.against],
                       check=True, capture_output=True)
        try:
            print(f'running {args.against} ...', file=sys.stderr)
            old = [_run_tree(tree, args, os.path.join(tmp, 'old1.json'))]
            print('running this tree ...', file=sys.stderr)
            new = _run_tree(ROOT, args, os.path.join(tmp, 'new.json'))
            print(f'running {args.against} again ...', file=sys.stderr)
            old.append(_run_tree(tree, args, os.path.join(tmp, 'old2.json')))
        finally:
            subprocess.run(['git', '-C', ROOT, 'worktree', 'remove', '--force', tree],
                           capture_output=True)
    old_mean = {k: 0.5 * (old[0][k] + old[1][k]) for k in old[0]}
    print(f'{len(args.seeds)} clips x {args.frames} frames, workers {args.workers}; '
          f'{args.against} = mean of its runs before and after')
    print(f'{"":<22}{args.against:>12}{"this tree":>12}{"ratio":>8}')
    for label, key, fmt in ROWS:
        ratio = new[key] / old_mean[key] if old_mean[key] else float('nan')
        print(f'{label:<22}{fmt.format(old_mean[key]):>12}{fmt.format(new[key]):>12}'
              f'{ratio:>8.2f}')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump({'against': args.against, 'old': old, 'new': new}, fh, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())

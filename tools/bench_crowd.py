#!/usr/bin/env python3
"""Several people before one mirror, pairing and fitting (issue 17's bench): per people
count, pairing accuracy, identity switches per 1,000 person-frames, per-person MPJPE /
PA-MPJPE / N-MPJPE, the mirror normal's error and ms per frame (all people of a frame).

Synthetic crowds (synth/crowd.py: the bench scene's person plus others on the same floor,
one crossing, people leaving the view, reflections cut by the image edge, keypoints hidden
behind nearer bodies: synth/occlusion.py, --no-occlusion for every keypoint seen as
before; default noise),
ID-less shuffled detections paired frame by frame (RoleTracker) and fitted by a
SceneFitter (one body per track, one mirror normal). The 1-person rows are the same
scenes with only their first person; with --alone, rows "N alone" fit each person of the
N-person crowds on their own (their detections only, as hidden by the crowd); with --solo,
rows "N solo" fit each as if alone in the room (the same noise draws, hidden by no one
else): the per-person reference without the crowd.

    python tools/bench_crowd.py --people 1 2 3 4 --frames 60 --alone --solo
    python tools/bench_crowd.py --people 1 3 --offline   # tracks smoothed, as offline
    python tools/bench_crowd.py --people 2 3 4 --pairing-only --seeds 24 25 ... 35

``--rays 8`` also splits PA-MPJPE by person-frames whose reflection stands almost straight
behind its person (the rays to both under 8 deg apart) and the others; ``--hidden 15`` by
person-frames whose reflection was seen by fewer than 15 keypoints (hidden behind people
or out of the image) and the others. Seeds 0-11 by
default: per-person figures of 4 seeds move by 10-25% with one track's
cold start (docs/benchmarks.md). The last lines give each crowd row against the 1-person
row and against the same people alone (and solo).
"""

import argparse
import json
import sys
import time

import numpy as np


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seeds', type=int, nargs='+', default=list(range(12)))
    p.add_argument('--people', type=int, nargs='+', default=[1, 2, 3, 4])
    p.add_argument('--frames', type=int, default=60)
    p.add_argument('--alone', action='store_true', help='also fit each person of a crowd on '
                   'their own (rows "N alone"): the per-person reference on the same noise')
    p.add_argument('--solo', action='store_true', help='also fit each person of a crowd '
                   'as if alone in the room (rows "N solo": the same noise draws, no one else '
                   'hiding their keypoints): the per-person reference without the crowd')
    p.add_argument('--rays', type=float, default=None, metavar='DEG',
                   help='also split each row\'s PA-MPJPE by person-frames whose rays to the '
                   'person and to the reflection are under DEG degrees apart (near-degenerate '
                   'views) and the others')
    p.add_argument('--hidden', type=int, default=None, metavar='N',
                   help='also split each row\'s PA-MPJPE by person-frames whose reflection was '
                   'seen by fewer than N keypoints and the others')
    p.add_argument('--pairing-only', action='store_true', help='pair, do not fit: '
                   'pairing accuracy and identity switches per people count (seconds)')
    p.add_argument('--no-occlusion', action='store_true', help='every keypoint detected, '
                   'also those hidden behind a nearer body (the crowds of before occlusion)')
    p.add_argument('--own-scale', action='store_true', help='each track at its own scale '
                   '(its stature estimate), not the scene\'s shared mirror offset')
    p.add_argument('--offline', action='store_true', help='smooth every track after the '
                   'pass, as mirror-pose fit does (fitting/smoother.py; every row, the '
                   '1-person, alone and solo ones too); ms a frame stays the pass\'s')
    p.add_argument('--noise-corr', type=float, default=0.0, metavar='RHO',
                   help='the keypoint jitter correlated from frame to frame (AR(1), the same '
                   'spread; 0: drawn afresh each frame, the default noise)')
    p.add_argument('--json', help='write the rows here')
    args = p.parse_args(argv)

    import torch

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.eval.crowd import alone, mirror_seen, ray_angles, run_crowd, \
        score_crowd, solo
    from mirror_pose_ros.synth.crowd import make_crowd, score_pairing
    from mirror_pose_ros.synth.scene import NoiseConfig

    torch.set_num_threads(1)
    model = load_body_model()
    noise = NoiseConfig(hidden_drop=0.0 if args.no_occlusion else 0.85,
                        corr=args.noise_corr)
    if args.pairing_only:
        return pairing_only(args, model, noise)
    rows = []
    for people in args.people:
        for seed in args.seeds:
            crowd = make_crowd(model, np.random.default_rng(seed), people=people,
                               frames=args.frames, noise=noise)
            pairings, fits, ms, _ = run_crowd(model, crowd, share_scale=not args.own_scale,
                                              offline=args.offline)
            answers = [[(q.real, q.mirror, q.real_track) for q in a] for a in pairings]
            row = {'people': people, 'seed': seed, **score_pairing(crowd, answers),
                   **score_crowd(crowd, pairings, fits),
                   'ms_p50': float(np.median(ms[1:])), 'ms_p99': float(np.percentile(ms[1:], 99))}
            if args.rays is not None:
                row['rays'] = ray_angles(crowd, pairings, fits).tolist()
            if args.hidden is not None:
                row['mirror_seen'] = mirror_seen(crowd, pairings, fits).tolist()
            rows.append(row)
            print(json.dumps({k: round(v, 3) if isinstance(v, float) else v
                              for k, v in row.items() if k not in ('rays', 'mirror_seen')}),
                  flush=True)
            refs = [('alone', alone)] * (people > 1 and args.alone) + \
                [('solo', solo)] * (people > 1 and args.solo)
            for label, make in refs:  # the same people, each fitted on their own
                for k in range(people):
                    one = make(crowd, k)
                    pairings, fits, ms, _ = run_crowd(model, one, offline=args.offline)
                    answers = [[(q.real, q.mirror, q.real_track) for q in a] for a in pairings]
                    rows.append({'people': f'{people} {label}', 'seed': seed, 'person': k,
                                 **score_pairing(one, answers),
                                 **score_crowd(one, pairings, fits),
                                 'ms_p50': float(np.median(ms[1:])),
                                 'ms_p99': float(np.percentile(ms[1:], 99))})
    print(f'{"people":>8}{"paired":>9}{"switch/1k":>10}{"MPJPE":>8}{"PA":>7}{"N":>7}'
          f'{"layout":>8}{"normal":>8}{"ms p50":>8}{"ms p99":>8}')
    labels = [p for p in args.people] + [f'{p} {label}' for label, on in (
        ('alone', args.alone), ('solo', args.solo)) if on for p in args.people if p > 1]
    means = {}
    for people in labels:
        sel = [r for r in rows if r['people'] == people]
        pairable = sum(r['pairable'] for r in sel)
        right = sum(r['right'] for r in sel)
        w = np.array([r['fitted'] for r in sel], float)

        def avg(k, sel=sel, w=w):
            v, ok = np.array([r[k] for r in sel], float), w > 0  # (a person never fitted
            return float((w[ok] * v[ok]).sum() / max(w[ok].sum(), 1))  # alone: no figure)
        means[people] = [avg(k) for k in ('mpjpe_mm', 'pa_mpjpe_mm', 'n_mpjpe_mm')]
        print(f'{str(people):>8}{100 * right / max(pairable, 1):>8.1f}%'
              f'{1000 * sum(r["id_switches"] for r in sel) / max(right, 1):>10.2f}'
              f'{avg("mpjpe_mm"):>8.1f}{avg("pa_mpjpe_mm"):>7.1f}{avg("n_mpjpe_mm"):>7.1f}'
              f'{avg("layout_mm"):>8.1f}{avg("normal_err_deg"):>8.2f}'
              f'{np.median([r["ms_p50"] for r in sel]):>8.1f}'
              f'{max(r["ms_p99"] for r in sel):>8.1f}')
    for people in [p for p in args.people if p > 1]:
        for ref in (1, f'{people} alone', f'{people} solo'):
            if ref in means:
                change = '  '.join(f'{name} {100 * (a / b - 1):+.1f}%' for name, a, b in
                                   zip(('MPJPE', 'PA', 'N'), means[people], means[ref]))
                print(f'{people} people against {"the 1-person row" if ref == 1 else ref}: '
                      f'{change}')
    print_splits(rows, args)
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(rows, fh, indent=1)
    return 0


def pairing_only(args, model, noise):
    """--pairing-only: the RoleTracker over each crowd's frames, no fitting. Prints per
    people count the pairing accuracy, wrong pairings and switches per 1,000, and the
    accuracy on the person-frames whose two views share 4 or more joints (what the
    mirror's geometry can pair: score_pairing)."""
    from mirror_pose_ros.detect.pairing import RoleTracker
    from mirror_pose_ros.synth.crowd import make_crowd, score_pairing
    print(f'{"people":>8}{"paired":>9}{"wrong":>7}{"switch/1k":>10}{"ms/frame":>10}'
          f'{"paired, 4+ common":>19}')
    for people in args.people:
        total = {'pairable': 0, 'right': 0, 'wrong': 0, 'id_switches': 0,
                 'pairable_common': 0, 'right_common': 0}
        seconds = frames = 0
        for seed in args.seeds:
            crowd = make_crowd(model, np.random.default_rng(seed), people=people,
                               frames=args.frames, noise=noise)
            tracker = RoleTracker()
            t0 = time.perf_counter()
            answers = [[(q.real, q.mirror, q.real_track) for q in tracker.update(f)]
                       for f in crowd.frames]
            seconds += time.perf_counter() - t0
            frames += len(crowd.frames)
            score = score_pairing(crowd, answers)
            for k in total:
                total[k] += score[k]
        print(f'{people:>8}{100 * total["right"] / max(total["pairable"], 1):>8.2f}%'
              f'{total["wrong"]:>7}{1000 * total["id_switches"] / max(total["right"], 1):>10.2f}'
              f'{1000 * seconds / max(frames, 1):>10.1f}'
              f'{100 * total["right_common"] / max(total["pairable_common"], 1):>18.2f}%',
              flush=True)
    return 0


def print_splits(rows, args):
    """--rays / --hidden: each row's PA-MPJPE on the person-frames under the limit and on
    the others."""
    splits = [('rays', args.rays, 'with rays under {:g} deg apart'),
              ('mirror_seen', args.hidden, 'whose reflection was seen by under {:g} keypoints')]
    for key, limit, what in splits:
        if limit is None:
            continue
        for people in args.people:
            d = np.array([x for r in rows if r['people'] == people for x in r[key]])
            if not len(d):
                continue
            low = d[:, 0] < limit
            there, other = (f'{d[m, 1].mean():.1f}' if m.any() else 'n/a' for m in (low, ~low))
            print(f'{people} people: {100 * low.mean():.1f}% of person-frames '
                  f'{what.format(limit)}, PA-MPJPE {there} mm there, {other} elsewhere')


if __name__ == '__main__':
    sys.exit(main())

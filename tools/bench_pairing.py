"""Pairing several people with their reflections, without IDs (issue 17's bench, pairing
part): synthetic crowds (synth/crowd.py: 2-4 people on one floor before one mirror, one
walking across, detector-like noise, people leaving the view), shuffled detections,
:class:`~mirror_pose_ros.detect.pairing.RoleTracker` frame by frame (causal, as live).

    python tools/bench_pairing.py --seeds 0 1 2 3 4 5 --people 2 3 4 --frames 90
"""

import argparse
import json
import sys

import numpy as np


def main(argv=None):
    """Print one line per crowd and the totals per people count."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2, 3])
    p.add_argument('--people', type=int, nargs='+', default=[2, 3, 4])
    p.add_argument('--frames', type=int, default=90)
    p.add_argument('--json', help='write the rows here')
    args = p.parse_args(argv)

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.detect.pairing import RoleTracker
    from mirror_pose_ros.synth.crowd import make_crowd, score_pairing

    model = load_body_model()
    rows = []
    for people in args.people:
        for seed in args.seeds:
            crowd = make_crowd(model, np.random.default_rng(seed), people=people,
                               frames=args.frames)
            tracker = RoleTracker()
            answers = [[(q.real, q.mirror, q.real_track) for q in tracker.update(f)]
                       for f in crowd.frames]
            row = {'people': people, 'seed': seed, **score_pairing(crowd, answers)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    for people in args.people:
        sel = [r for r in rows if r['people'] == people]
        pairable = sum(r['pairable'] for r in sel)
        right = sum(r['right'] for r in sel)
        print(f'{people} people: {right}/{pairable} person-frames paired right '
              f'({100 * right / max(pairable, 1):.1f}%), {sum(r["wrong"] for r in sel)} '
              f'wrong, {sum(r["id_switches"] for r in sel)} identity switches')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())

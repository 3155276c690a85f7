"""`mirror-pose model-info`: the body model that would be used."""

import json
import time

from mirror_pose_ros.cli.common import add_model_arg

NAME = 'model-info'
PARSER = dict(help='print the body model that would be used',
              description='Load the body model and print its name, file, vertex '
                          'and joint counts and keypoint formats.')


def add_arguments(p):
    """The subcommand's flags."""
    add_model_arg(p)
    p.add_argument('--json', action='store_true', help='print JSON instead of text')


def run(args):
    """Run the subcommand; returns its exit code."""
    import torch

    from mirror_pose_ros.body import keypoints as kpfmt
    from mirror_pose_ros.body.io import load_body_model

    t0 = time.perf_counter()
    model = load_body_model(args.model)
    load_s = time.perf_counter() - t0
    with torch.no_grad():
        out = model(return_vertices=True)
    v = out.vertices[0]
    info = {
        'name': model.name,
        'file': model.source,
        'vertices': model.num_vertices,
        'faces': int(model.faces.shape[0]),
        'joints': int(out.joints.shape[1]),
        'betas': model.num_betas,
        'pose_correctives': model.posedirs is not None,
        'keypoint_formats': {fmt: n for fmt, n in model.keypoint_formats.items()},
        'stature_m_betas0': round(float(v[:, 1].max() - v[:, 1].min()), 4),
        'load_s': round(load_s, 4),
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f'model:      {info["name"]}')
    print(f'file:       {info["file"]}')
    print(f'vertices:   {info["vertices"]}   faces: {info["faces"]}')
    print(f'joints:     {info["joints"]} (SMPL kinematic tree)   betas: {info["betas"]}')
    print(f'pose correctives: {"yes" if info["pose_correctives"] else "none (zero)"}')
    for fmt, n in info['keypoint_formats'].items():
        print(f'keypoints:  {fmt} ({n}): {", ".join(kpfmt.FORMATS[fmt][:6])}, ...')
    print(f'stature at betas=0: {info["stature_m_betas0"]:.3f} m   loaded in '
          f'{1000 * load_s:.0f} ms')
    return 0

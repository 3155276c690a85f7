"""`mirror-pose synth`: one synthetic clip in EasyMocap's layout, with ground truth."""

from mirror_pose_ros.cli.common import add_model_arg

NAME = 'synth'
PARSER = dict(help='write a synthetic clip (EasyMocap layout + ground truth)',
              description='Generate one synthetic gym-mirror clip and write it as '
                          'EasyMocap annotation JSONs (annots/) with gt.npz.')


def add_arguments(p):
    """The subcommand's flags."""
    add_model_arg(p)
    p.add_argument('out', help='output folder')
    p.add_argument('--seed', type=int, default=0, help='scene generator seed')
    p.add_argument('--frames', type=int, default=60, help='frames of the clip')
    p.add_argument('--motion', default=None, help='squat, lunge, jumping_jack, arm_raises, '
                   'torso_twist, bending or jump (default: random)')
    p.add_argument('--noise', type=float, default=1.0, help='keypoint noise multiple')
    p.add_argument('--no-ids', action='store_true',
                   help='write personID -1 and shuffle the two people (role assignment test)')


def run(args):
    """Run the subcommand; returns its exit code."""
    import numpy as np

    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.synth.scene import make_scene, NoiseConfig
    from mirror_pose_ros.synth.write import write_scene

    model = load_body_model(args.model)
    rng = np.random.default_rng(args.seed)
    scene = make_scene(model, rng, frames=args.frames, motion=args.motion,
                       noise=NoiseConfig().scaled(args.noise))
    annots = write_scene(scene, args.out, ids=not args.no_ids,
                         shuffle_rng=rng if args.no_ids else None)
    print(f'wrote {scene.frames} frames ({scene.motion}, stature {scene.stature:.2f} m, '
          f'focal {scene.K[0, 0]:.0f} px) to {annots}; ground truth in {args.out}/gt.npz')
    return 0

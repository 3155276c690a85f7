"""`mirror-pose calibrate`: mirror normal and focal length from annotations."""

import sys

from mirror_pose_ros.cli.common import add_camera_args, add_model_arg, check_focal_args, \
    focal_text, focal_uncertainty, given_focal, read_K

NAME = 'calibrate'
PARSER = dict(help='mirror normal and focal length from annotations',
              description='Estimate v0 (the mirror normal\'s vanishing point) from '
                          'person/reflection keypoint correspondences, v1 from '
                          'mirror-edge segments (--edges or the files\' vanish_line), '
                          'the focal length (or from the upright body direction when '
                          'there are no lines), K and the mirror normal.')


def add_arguments(p):
    """The subcommand's flags."""
    p.add_argument('annots', help='folder of EasyMocap or OpenPose annotation JSONs')
    add_camera_args(p)
    p.add_argument('--free-principal-point', action='store_true',
                   help='estimate the principal point from three vanishing points '
                        '(default: the image centre, more stable)')
    p.add_argument('--auto-focal', action='store_true',
                   help='with no edges and no --focal: estimate the focal length from the '
                        'keypoints alone by fitting the body (about 20 s)')
    p.add_argument('--scene-image', metavar='PNG', default=None,
                   help='an image of the scene (e.g. detect\'s scene.png): its floor seams '
                        'and wall edges give the mirror edges, unless --edges')
    add_model_arg(p)
    p.add_argument('--json', metavar='PATH', help='write the result as JSON')


def run(args):
    """Run the subcommand; returns its exit code."""
    import numpy as np

    from mirror_pose_ros.geometry.calibration import calibrate, read_edges_file
    from mirror_pose_ros.io.annotations import folder_repairs, read_folder

    try:
        check_focal_args(args)
    except ValueError as exc:
        print(f'mirror-pose calibrate: error: {exc}', file=sys.stderr)
        return 2
    frames, errors = read_folder(args.annots)
    for e in errors:
        print(f'warning: skipped {e["reason"]}', file=sys.stderr)  # (it names the file)
    repairs = folder_repairs(frames)
    if repairs:
        print(f'warning: input repaired: {repairs.line()}', file=sys.stderr)
    from mirror_pose_ros.detect.slots import needs_slots, slot_frames
    if needs_slots(frames):  # several people, no ids: every pair's correspondences count
        frames, crowd = slot_frames(frames)
        print(f'paired the people over the clip (no ids in the files): {crowd["pairs"]} '
              f'pairs in {len(frames)} frames', file=sys.stderr)
    if not frames:
        print('mirror-pose calibrate: error: no readable annotation file', file=sys.stderr)
        return 2
    sizes = {fr.image_size for fr in frames if fr.image_size}
    if args.image_size:
        size = tuple(args.image_size)
    elif len(sizes) == 1:
        size = sizes.pop()
    else:
        print('mirror-pose calibrate: error: image size unknown or not the same in every '
              'file; pass --image-size W H', file=sys.stderr)
        return 2
    edges = read_edges_file(args.edges) if args.edges else None
    if edges is None and args.scene_image:
        from mirror_pose_ros.offline import scene_lines
        edges, lines = scene_lines(frames, size, args.scene_image)
        found = 'no plausible v1' if edges is None else (
            f'{lines["parallel"]} segments to v1, {lines["perpendicular"]} to v0, focal '
            f'{focal_text(lines["focal_px"], size[0])}')
        print(f'scene lines of {args.scene_image}: {lines and lines["segments"]} segments; '
              f'{found}')
    K = read_K(args.K) if args.K else None

    def auto_focal(pairs, v0):
        from mirror_pose_ros.body.io import load_body_model
        from mirror_pose_ros.fitting.focal import focal_by_fit
        from mirror_pose_ros.types import Observation

        obs = [Observation(real=r, mirror=m, image_size=size, frame=name)
               for name, r, m in pairs]
        print('annotation-free focal: fitting the body at 7 focal lengths ...',
              file=sys.stderr, flush=True)
        return focal_by_fit(load_body_model(args.model), obs, v0,
                            progress=lambda i, n: print(f'  {i}/{n}', file=sys.stderr,
                                                        flush=True))

    try:
        focal = given_focal(args, size[0])
    except ValueError as exc:
        print(f'mirror-pose calibrate: error: {exc}', file=sys.stderr)
        return 2
    cal = calibrate(frames, size, edges=edges, focal=focal, K=K,
                    free_principal_point=args.free_principal_point,
                    auto_focal=auto_focal if args.auto_focal else None)
    cal.errors = errors + cal.errors

    def fmt(v):
        return 'n/a' if v is None else np.array2string(np.asarray(v), precision=4,
                                                       suppress_small=True)
    print(f'frames: {len(frames)}  pairs: {len(cal.roles)}  correspondences: '
          f'{cal.correspondences}  inliers: {cal.inliers}')
    if cal.v0 is not None:
        finite = abs(cal.v0[2]) > 1e-9
        where = f'({cal.v0[0] / cal.v0[2]:.1f}, {cal.v0[1] / cal.v0[2]:.1f}) px' if finite \
            else 'at infinity'
        print(f'v0 (mirror normal): {fmt(cal.v0)} = {where}, sigma {cal.v0_sigma_deg:.3f} deg')
    print(f'v1 (parallel to mirror): {fmt(cal.v1)}')
    print(f'focal: {"n/a" if cal.focal_px is None else focal_text(cal.focal_px, size[0])} '
          f'({cal.focal_source or "not determined"}){focal_uncertainty(cal.focal_info, size[0])}')
    print(f'K: {fmt(cal.K)}')
    print(f'normal: {fmt(cal.normal)}')
    for e in cal.errors:
        print(f'note: {e.get("stage", e.get("frame", ""))}: {e["reason"]}')
    if args.json:
        from mirror_pose_ros.io.annotations import atomic_write_json
        atomic_write_json(args.json, {**cal.to_json(), 'input_repairs': repairs.to_json()})
        print(f'wrote {args.json}')
    return 0 if cal.v0 is not None else 1

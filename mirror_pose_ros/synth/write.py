"""Write a synthetic scene in EasyMocap's annotation layout, with ground truth apart.

``OUT/annots/NNNNNN.json`` (personID 0 = real, 1 = reflection, plus ``K``; the first frame
also carries the mirror edges as ``vanish_line``) and ``OUT/gt.npz`` (3D joints and
keypoints, SMPL parameters, camera, plane) so every tool reads the same data.
"""

from pathlib import Path

import numpy as np

from mirror_pose_ros.io.annotations import write_easymocap_frame


def write_scene(scene, out_dir, ids=True, shuffle_rng=None):
    """Write ``scene``; ``ids=False`` writes personID -1 (unknown), ``shuffle_rng`` shuffles
    the order of the two people per frame. Returns the annotation folder."""
    out = Path(out_dir)
    annots = out / 'annots'
    for t in range(scene.frames):
        people = [(0, scene.kp2d[t]), (1, scene.mirror_kp2d[t])]
        if shuffle_rng is not None and shuffle_rng.random() < 0.5:
            people = people[::-1]
        if not ids:
            people = [(-1, kp) for _, kp in people]
        lines = None
        if t == 0 and scene.mirror_edges is not None:
            conf = np.ones((2, 2, 1))
            lines = [np.concatenate([scene.mirror_edges['parallel'], conf], -1), [],
                     np.concatenate([scene.mirror_edges['vertical'], conf], -1)]
        write_easymocap_frame(annots / f'{t:06d}.json', f'images/{t:06d}.jpg',
                              scene.image_size, people, K=scene.K, vanish_lines=lines)
    np.savez_compressed(
        out / 'gt.npz', K=scene.K, plane_normal=scene.plane_normal,
        plane_offset=scene.plane_offset, betas=scene.betas, stature=scene.stature,
        body_pose=scene.body_pose, global_orient=scene.global_orient, transl=scene.transl,
        mirror_global_orient=scene.mirror_global_orient,
        mirror_body_pose=scene.mirror_body_pose, mirror_transl=scene.mirror_transl,
        joints3d=scene.joints3d, kp3d=scene.kp3d, mirror_kp3d=scene.mirror_kp3d,
        clean2d=scene.clean2d, mirror_clean2d=scene.mirror_clean2d, motion=scene.motion)
    return annots

"""Result writers: EasyMocap-layout SMPL and keypoints3d JSON, camera, mirror, summary.

EasyMocap's SMPL files hold ``[{"id", "Rh": [[3]], "Th": [[3]], "poses": [[72]],
"shapes": [[10]]}]`` where the body is ``R(Rh) @ smpl(poses with a zero root, shapes) +
Th`` -- a rotation about the origin. SMPL's ``global_orient`` rotates about the shaped
pelvis J0, so ``Th = transl + J0 - R J0``.
"""

import json
from pathlib import Path

import numpy as np

from mirror_pose_ros.body.kinematics import rodrigues
from mirror_pose_ros.io.annotations import atomic_write_json
from mirror_pose_ros.types import BodyParams


def easymocap_smpl_entry(person_id, params, rest_root):
    """One entry of an EasyMocap SMPL file from BodyParams and the rest pelvis (3,)."""
    # (numpy Rodrigues, = body.lbs.batch_rodrigues to 1e-12: a torch call per entry was
    # ~8% of mirror-pose fit's time, two entries per frame and pass)
    rot = rodrigues(np.asarray(params.global_orient, dtype=np.float64))
    th = params.transl + rest_root - rot @ rest_root
    poses = np.concatenate([np.zeros(3), params.body_pose])
    return {'id': int(person_id), 'Rh': [params.global_orient.tolist()], 'Th': [th.tolist()],
            'poses': [poses.tolist()], 'shapes': [params.betas.tolist()]}


def params_from_easymocap(entry, rest_root_fn):
    """BodyParams from an EasyMocap SMPL entry; rest_root_fn(betas (10,)) -> J0 (3,)."""
    betas = np.asarray(entry['shapes'], dtype=np.float64).reshape(-1)
    orient = np.asarray(entry['Rh'], dtype=np.float64).reshape(3)
    poses = np.asarray(entry['poses'], dtype=np.float64).reshape(-1)
    th = np.asarray(entry['Th'], dtype=np.float64).reshape(3)
    rot = rodrigues(orient)
    j0 = rest_root_fn(betas)
    return BodyParams(betas, orient, poses[3:72], th - j0 + rot @ j0)


def frame_entries(result, rest_root, person_id=0):
    """The smpl/ and keypoints3d/ entries of one FitResult: ids ``person_id`` the person
    and ``person_id + 1`` the reflection (when fitted). Returns (smpl, keypoints3d) lists."""
    smpl = [easymocap_smpl_entry(person_id, result.real, rest_root)]
    kps = [{'id': person_id, 'keypoints3d': np.c_[result.keypoints, np.ones(25)]
            .round(6).tolist()}]
    if result.mirror is not None:
        smpl.append(easymocap_smpl_entry(person_id + 1, result.mirror, rest_root))
        kps.append({'id': person_id + 1, 'keypoints3d': np.c_[
            result.mirror_keypoints, np.ones(25)].round(6).tolist()})
    return smpl, kps


def write_frame_results(out_dir, name, result, rest_root):
    """smpl/NAME.json and keypoints3d/NAME.json of one FitResult (id 0 real, 1 mirror)."""
    out = Path(out_dir)
    for sub, entries in zip(('smpl', 'keypoints3d'), frame_entries(result, rest_root)):
        atomic_write_json(out / sub / f'{name}.json', entries, indent=None)


def add_frame_results(out_dir, name, result, rest_root, person_id):
    """Add one more pair's fit to smpl/NAME.json and keypoints3d/NAME.json (ids
    ``person_id`` the person, ``person_id + 1`` the reflection), replacing entries of those
    ids; the files are made when the frame has none yet."""
    out = Path(out_dir)
    ids = {person_id, person_id + 1}
    for sub, new in zip(('smpl', 'keypoints3d'), frame_entries(result, rest_root, person_id)):
        path = out / sub / f'{name}.json'
        old = [e for e in read_json(path) if e.get('id') not in ids] if path.is_file() else []
        atomic_write_json(path, sorted(old + new, key=lambda e: e['id']), indent=None)


def read_json(path):
    """A JSON file's content."""
    with open(path) as fh:
        return json.load(fh)

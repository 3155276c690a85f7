"""Several people before one mirror, with ground truth: the scene of
:func:`~mirror_pose_ros.synth.scene.make_scene` (its camera, mirror, floor and first
person) and more people of other statures and motions on the same floor, at other depths
and places, some walking across, each reflected in the same mirror.

Detections are detector-like (:func:`~mirror_pose_ros.synth.scene.detector_keypoints`);
keypoints outside the image get confidence 0, keypoints hidden behind a nearer body
(:mod:`~mirror_pose_ros.synth.occlusion`: a person in front of their own or another's
reflection, people crossing) are mostly missed (``noise.hidden_drop``), and a body with
fewer than 4 visible keypoints is out of view that frame (people enter and leave; a
reflection may be cut off by the image edge). Frames list the visible bodies in a
shuffled order, without IDs.

Shapes: ``truth[t]`` is a list of (person k, view) per detection of frame t, view 0 the
person and 1 the reflection; ``frames[t]`` the matching (25, 3) keypoints.
"""

from dataclasses import dataclass
from typing import List, Optional, Tuple

import cv2
import numpy as np
import torch

from mirror_pose_ros.geometry.mirror import reflect_points
from mirror_pose_ros.synth import occlusion
from mirror_pose_ros.synth.motions import MOTIONS, motion_sequence
from mirror_pose_ros.synth.scene import FLIP25, FOOT_IDS, NoiseConfig, _axis_angle, \
    betas_for_stature, detector_keypoints, make_scene, project_np


@dataclass
class Crowd:
    """A multi-person clip: the base scene, each person's 3D keypoints and the shuffled
    detections with their truth."""

    scene: object
    kp3d: np.ndarray                  # (P, T, 25, 3) people, camera frame
    mirror_kp3d: np.ndarray           # (P, T, 25, 3) their reflections, detector labels
    frames: List[List[np.ndarray]]    # per frame: the visible detections (25, 3)
    truth: List[List[Tuple[int, int]]]  # per frame: (person, view) of each detection
    # per person: (their person's, their reflection's) detections (T, 25, 3) as they would
    # be with no one else in the room: the same noise draws, hidden only by themselves
    solo: Optional[List[Tuple[np.ndarray, np.ndarray]]] = None


def make_crowd(model, rng, people=3, frames=60, fps=30.0, noise=None, crossing=True):
    """A scene with ``people`` people (2-4 is what the bench uses)."""
    noise = noise or NoiseConfig()
    scene = make_scene(model, rng, frames=frames, fps=fps, noise=noise)
    up, n = np.asarray(scene.up), np.asarray(scene.plane_normal)
    u = np.cross(n, up)
    u /= np.linalg.norm(u)
    floor = float((scene.kp3d[:, FOOT_IDS] @ up).min())
    root0 = scene.kp3d[:, 8].mean(0)                    # mid-hip of person 0, mean
    kp = [scene.kp3d]
    for k in range(1, people):
        betas = betas_for_stature(model, rng.uniform(1.5, 1.95), rng)
        pose, lift = motion_sequence(rng.choice(sorted(MOTIONS)), frames, fps, rng)
        yaw = cv2.Rodrigues(up / np.linalg.norm(up) * rng.uniform(-np.pi, np.pi))[0]
        rot = np.stack([yaw @ cv2.Rodrigues(scene.global_orient[t])[0]
                        for t in range(frames)])
        f32 = dict(dtype=torch.float32)
        with torch.no_grad():
            out = model(betas=torch.as_tensor(betas, **f32).expand(frames, -1),
                        body_pose=torch.as_tensor(pose, **f32),
                        global_orient=torch.as_tensor(_axis_angle(rot), **f32))
        body = out.keypoints.numpy().astype(np.float64)  # root at the origin
        side = rng.choice([-1.0, 1.0]) * rng.uniform(0.8, 1.6)
        start, end = side * u, (-side * u if crossing and k == 1 else side * u)
        depth = rng.uniform(-0.6, 0.6) * np.cross(u, up)   # nearer or farther
        t = np.linspace(0, 1, frames)[:, None]
        place = root0 + (1 - t) * start + t * end + depth
        body = body + place[:, None, :]
        # Stand on the floor (the lowest foot on it), lifted where the motion jumps.
        low = (body[:, FOOT_IDS] @ up).min(1)
        body = body + ((floor - low) + lift)[:, None, None] * up
        # In front of the mirror (n . x > d on the person's side), 0.3 m at least.
        gap = (body @ n - scene.plane_offset).min()
        if gap < 0.3:
            body = body + (0.3 - gap) * n
        kp.append(body)
    kp3d = np.stack(kp)
    mkp3d = np.stack([reflect_points(b, n, scene.plane_offset)[:, FLIP25] for b in kp3d])
    dets = []
    for body in list(kp3d) + list(mkp3d):
        clean = project_np(body, scene.K)
        d = detector_keypoints(clean, body[..., 2] - body[..., 2].mean(1, keepdims=True),
                               rng, noise, np.ptp(clean[..., 1], axis=1))
        w, h = scene.image_size
        outside = (d[..., 0] < 0) | (d[..., 1] < 0) | (d[..., 0] >= w) | (d[..., 1] >= h) | \
            (body[..., 2] < 0.2)
        d[outside] = 0.0
        dets.append(d)
    clean_dets = [d.copy() for d in dets]
    draws = [None] * len(dets)
    if noise.hidden_drop > 0:  # bodies in front hide keypoints (synth/occlusion.py)
        hide = occlusion.hidden(np.concatenate([kp3d, mkp3d]),
                                np.arange(2 * people) < people, scene.K)
        for b, (d, h) in enumerate(zip(dets, hide)):
            draws[b] = rng.random(h.shape)
            _hide(d, h, draws[b], noise.hidden_drop)
    solo = []
    for k in range(people):
        own = [clean_dets[k].copy(), clean_dets[people + k].copy()]
        if noise.hidden_drop > 0:  # (only their own person can hide their reflection)
            hide = occlusion.hidden(np.stack([kp3d[k], mkp3d[k]]), [True, False], scene.K)
            for d, h, r in zip(own, hide, (draws[k], draws[people + k])):
                _hide(d, h, r, noise.hidden_drop)
        solo.append(tuple(own))
    frames_out, truth = [], []
    for t in range(frames):
        items = [((k % people, k // people), dets[k][t]) for k in range(2 * people)
                 if (dets[k][t][:, 2] > 0).sum() >= 4]
        order = rng.permutation(len(items))
        frames_out.append([items[i][1] for i in order])
        truth.append([items[i][0] for i in order])
    return Crowd(scene, kp3d, mkp3d, frames_out, truth, solo)


def _hide(d, h, draws, drop):
    """Detections d (T, 25, 3) where h (T, 25) says hidden: missed where draws < drop,
    else seen at half the confidence (in place)."""
    missed = h & (draws < drop)
    d[missed] = 0.0
    d[h & ~missed, 2] *= 0.5


def score_pairing(crowd, pairings, common=4):
    """Pairing accuracy and identity switches of a tracker's answers.

    pairings[t]: list of (real index, mirror index, real track id) into ``crowd.frames[t]``.
    Returns {pairable: person-frames whose person and reflection were both visible,
    right, wrong (paired with someone else, or the roles reversed), accuracy
    (right / pairable), id_switches (a person's real track id changing between frames in
    which they were paired), pairable_common / right_common: of the pairable, those whose
    two views share at least ``common`` joints (after the left/right flip), and of them
    the ones paired right: the mirror's geometry can tell a pair only by its common joints
    (a reflection seen by 4-7 keypoints behind its person often shares 0-3)}.
    """
    pairable = right = wrong = switches = pairable_common = right_common = 0
    last_track = {}
    for t, frame_truth in enumerate(crowd.truth):
        seen = {}
        for i, (k, view) in enumerate(frame_truth):
            seen.setdefault(k, {})[view] = crowd.frames[t][i][:, 2] > 0
        both = {k for k, views in seen.items() if set(views) == {0, 1}}
        shared = {k for k in both
                  if int((seen[k][0] & seen[k][1][FLIP25]).sum()) >= common}
        pairable += len(both)
        pairable_common += len(shared)
        for real, mirror, track in pairings[t]:
            (kr, vr), (km, vm) = frame_truth[real], frame_truth[mirror]
            if kr == km and vr == 0 and vm == 1:
                right += 1
                right_common += int(kr in shared)
                if kr in last_track and last_track[kr] != track:
                    switches += 1
                last_track[kr] = track
            else:
                wrong += 1
    return {'pairable': pairable, 'right': right, 'wrong': wrong,
            'pairable_common': pairable_common, 'right_common': right_common,
            'accuracy': right / pairable if pairable else None, 'id_switches': switches}

"""The offline smoother (fitting/smoother.py): its per-component weights, a clip's error
before and after, what it leaves alone, the temporal term's weights."""

import numpy as np
import pytest
import torch

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.eval import metrics
from mirror_pose_ros.fitting import fast
from mirror_pose_ros.fitting.fitter import MirrorFitter, observations_from_scene
from mirror_pose_ros.fitting.sequence import SequenceRun
from mirror_pose_ros.fitting.smoother import TrackFrame, influence, pose_weights, \
    smooth_track, state_of
from mirror_pose_ros.synth.scene import make_scene
from mirror_pose_ros.types import Camera

B25 = kpfmt.BODY25.index
FLIP25 = kpfmt.FLIP['body25']


def _dims(joint):
    """The three body-pose components of SMPL joint ``joint`` (by name)."""
    j = kpfmt.SMPL24.index(joint) - 1
    return slice(3 * j, 3 * j + 3)


def test_pose_weights_raise_the_components_that_move_a_hidden_keypoint(body_model):
    infl = influence(body_model.double_precision())
    assert infl.shape == (69, 25)
    seen = np.ones((25, 3))
    assert np.allclose(pose_weights(infl, seen, seen.copy(), 3.0), 1.0)
    mirror = seen.copy()
    mirror[FLIP25[B25('left_wrist')], 2] = 0.0  # the reflection's (right-looking) wrist
    w = pose_weights(infl, seen, mirror, 3.0)
    # the left elbow's rotation moves the left wrist most (the embedded model's elbow
    # keypoint, from skinned vertices, a little): its components near x (1 + 3)
    assert np.all((w[_dims('left_elbow')] > 2.5) & (w[_dims('left_elbow')] <= 4.0))
    assert np.allclose(w[_dims('right_elbow')], 1.0)
    # the left shoulder's moves the elbow too: between
    assert np.all((w[_dims('left_shoulder')] > 1.0) & (w[_dims('left_shoulder')] < 4.0))
    # with one view only, every keypoint is weak: all moved components x 4
    assert np.allclose(pose_weights(infl, seen, None, 3.0)[_dims('left_knee')], 4.0)


def test_pose_weight_scales_the_temporal_rows(body_model):
    scene = make_scene(body_model, np.random.default_rng(2), frames=3, motion='squat')
    obs = observations_from_scene(scene)
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal)
    fitter.fit_frame(obs[0])
    state = fitter.previous_state
    stage = fitter.config['stages']['reflect_warm'][0]
    names = fitter._stage_names(stage, state)
    prev = {k: v.detach().clone() for k, v in state.items()}
    prev['body_pose'] = prev['body_pose'] + 0.1
    weighted = dict(prev, pose_weight=torch.full((1, 69), 4.0))
    rows = [fast.Problem(fitter, fitter.form, stage, names, fast.state_row(state, 0),
                         fitter._data(obs[1]), 0, p) for p in (prev, weighted)]
    r0, r1 = (p.evaluate(p.x0()) for p in rows)
    pose_rows = slice(-72, -3)  # the temporal terms are last: pose (69), then transl (3)
    s = np.sqrt(fitter.w['smooth_pose'])
    assert np.allclose(r0[pose_rows], -0.1 * s)
    assert np.allclose(r1[pose_rows], 2.0 * r0[pose_rows])  # sqrt(4) x
    assert np.allclose(r1[:-72], r0[:-72]) and np.allclose(r1[-3:], r0[-3:])


@pytest.fixture(scope='module')
def clip(body_model):
    """A 24-frame clip, its forward pass only, and its fitter."""
    scene = make_scene(body_model, np.random.default_rng(5), frames=24, motion='jumping_jack')
    obs = observations_from_scene(scene)
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal)
    kept = {}
    run = SequenceRun(fitter, obs, backward=False, smooth=False)
    run.run(lambda o, r: kept.__setitem__(o.frame, r))
    return scene, obs, fitter, [kept[o.frame] for o in obs]


def test_smoothing_lowers_a_clips_error(clip):
    scene, obs, fitter, results = clip
    frames = [TrackFrame(i, o, state_of(r), r) for i, (o, r) in enumerate(zip(obs, results))]
    smoothed = smooth_track(fitter, frames)
    before = metrics.pa_mpjpe(np.stack([r.keypoints for r in results]), scene.kp3d).mean()
    after = metrics.pa_mpjpe(np.stack([r.keypoints for r in smoothed]), scene.kp3d).mean()
    assert after < 0.95 * before, (before, after)
    assert all(r.extras['smoothed'] for r in smoothed)
    # the fitter itself is left as it was
    assert fitter.w['smooth_pose'] == fitter.config['weights']['smooth_pose']


def test_lone_frames_are_left_and_no_sweeps_change_nothing(clip):
    _, obs, fitter, results = clip
    idx = [0, 1, 2, 7]  # frame 7 has no neighbour among these
    frames = [TrackFrame(i, obs[i], state_of(results[i]), results[i]) for i in idx]
    out = smooth_track(fitter, frames, sweeps=2)
    assert out[3] is results[7]
    assert all(out[k] is not results[i] for k, i in enumerate(idx[:3]))
    assert all(a is b for a, b in zip(smooth_track(fitter, frames, sweeps=0),
                                      [results[i] for i in idx]))


def test_sequence_run_keeps_the_smoothed_fits(body_model, clip):
    scene, obs, _, results = clip
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal)
    kept, order = {}, []

    def keep(o, r):
        kept[o.frame] = r
        order.append(o.frame)
    run = SequenceRun(fitter, obs, backward=False, smooth=True)
    run.run(keep)
    assert run.phase == 'done' and len(order) == 2 * len(obs)  # each frame kept twice
    assert all(kept[o.frame].extras['smoothed'] and kept[o.frame].extras['pass'] ==
               'forward' for o in obs)
    # the smoothing started from the forward fits: their figures, kept as plain numbers
    assert run.kept[obs[3].frame]['body_pose'] == pytest.approx(
        [float(v) for v in results[3].real.body_pose])


def test_fit_sequence_gives_the_passes_fits_and_the_smoothings_progress(body_model, clip):
    """``passes`` holds the forward pass's fits (a smooth=False run's, to the digit) beside
    the smoothed ones; the run's steps reach their total through the smoothing."""
    scene, obs, _, results = clip
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal)
    passes = []
    smoothed = fitter.fit_sequence(obs, backward=False, passes=passes)
    assert len(passes) == len(obs) and all(s.extras['smoothed'] for s in smoothed)
    assert all(not p.extras.get('smoothed') for p in passes)
    assert np.array_equal(np.stack([p.keypoints for p in passes]),
                          np.stack([r.keypoints for r in results]))
    run = SequenceRun(MirrorFitter(body_model, Camera(scene.K), 'reflect',
                                   normal_prior=scene.plane_normal), obs, backward=False)
    seen = []
    run.run(lambda o, r: None, step=lambda: seen.append((run.phase, run.steps_done)))
    assert run.steps_total == 2 * len(obs) and seen[-1] == ('done', 2 * len(obs))
    during = [d for p, d in seen if p != 'done' and d > len(obs)]  # inside the smoothing
    assert len(during) >= 3 and during == sorted(during) and during[-1] <= 2 * len(obs)

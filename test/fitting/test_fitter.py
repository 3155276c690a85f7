"""The fitter on synthetic frames: exact data, warm starts, bad input, bench ordering."""

import numpy as np
import pytest

from mirror_pose_ros.eval import metrics
from mirror_pose_ros.eval.bench import BenchConfig, run_bench
from mirror_pose_ros.fitting.fitter import MirrorFitter, load_config, observations_from_scene
from mirror_pose_ros.synth.scene import make_scene, NoiseConfig
from mirror_pose_ros.types import Camera, Observation

EXACT = NoiseConfig(sigma_px=0.0, drop=0.0, occluded_drop=0.0, outliers=0.0, swap=0.0)


@pytest.fixture(scope='module')
def clean_scene(body_model):
    return make_scene(body_model, np.random.default_rng(3), frames=4, motion='squat',
                      noise=EXACT)


def test_reflect_recovers_exact_data(body_model, clean_scene):
    s = clean_scene
    fitter = MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=s.plane_normal,
                          height=s.stature)
    res = fitter.fit_frame(observations_from_scene(s)[0])
    assert metrics.mpjpe(res.keypoints[None], s.kp3d[:1])[0] < 15.0
    assert metrics.pa_mpjpe(res.keypoints[None], s.kp3d[:1])[0] < 10.0
    # A known stature fixes the scale only up to the shape's proportions, which keypoints
    # see partly (this subject is 1.54 m with betas far from the mean): within 4% of depth.
    depth = float(np.linalg.norm(s.kp3d[0].mean(0)))
    assert metrics.mrpe(res.keypoints[None], s.kp3d[:1])[0] < 0.04 * 1000 * depth
    assert metrics.normal_angle_deg(res.plane_normal, s.plane_normal) < 0.5
    assert res.reproj_px_real < 2.0 and res.reproj_px_mirror < 2.0
    # The reflected body's keypoints are the exact reflection of the real ones.
    refl = res.keypoints - 2.0 * (res.keypoints @ res.plane_normal - res.plane_offset)[:, None] \
        * res.plane_normal
    from mirror_pose_ros.body.keypoints import FLIP
    assert np.allclose(refl[FLIP['body25']], res.mirror_keypoints, atol=1e-3)


def test_warm_start_is_cheaper_than_cold(body_model, clean_scene):
    s = clean_scene
    fitter = MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=s.plane_normal)
    results = fitter.fit_sequence(observations_from_scene(s), backward=False)
    assert all(r is not None for r in results)
    assert max(r.iterations for r in results[1:]) < results[0].iterations


def test_missing_reflection_and_too_few_points_are_clear_errors(body_model, clean_scene):
    s = clean_scene
    fitter = MirrorFitter(body_model, Camera(s.K), 'reflect')
    with pytest.raises(ValueError, match='needs the reflection'):
        fitter.fit_frame(Observation(real=s.kp2d[0], mirror=None, image_size=(1920, 1080)))
    sparse = s.kp2d[0].copy()
    sparse[3:, 2] = 0.0
    with pytest.raises(ValueError, match='fewer than 4 visible keypoints'):
        fitter.fit_frame(Observation(real=sparse, mirror=s.mirror_kp2d[0],
                                     image_size=(1920, 1080)))
    with pytest.raises(ValueError, match='unknown method'):
        MirrorFitter(body_model, Camera(s.K), 'smplify')
    # A frame that cannot be fitted is skipped (None) and the sequence goes on.
    obs = observations_from_scene(s)[:2]
    obs[0] = Observation(real=sparse, mirror=s.mirror_kp2d[0], image_size=(1920, 1080))
    results = fitter.fit_sequence(obs)
    assert results[0] is None and results[1] is not None


def test_observation_rejects_nan_and_wrong_shape():
    with pytest.raises(ValueError, match=r'\(25, 3\)'):
        Observation(real=np.zeros((17, 3)), mirror=None, image_size=(10, 10))
    bad = np.zeros((25, 3))
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match='NaN'):
        Observation(real=bad, mirror=None, image_size=(10, 10))


def test_quick_bench_ordering(body_model):
    """The paper's ordering on noisy frames, and ours ahead of the published objective."""
    report = run_bench(body_model, BenchConfig.quick(seed=0))
    rows = {r['method']: r for r in report['rows']}
    mpjpe = {k: v['mpjpe_mm'] for k, v in rows.items()}
    assert mpjpe['single'] > mpjpe['paper-nosym']
    assert mpjpe['paper'] <= 0.5 * mpjpe['single']
    # The full bench's bar is 0.8x (measured by `mirror-pose bench`); 8-frame clips leave
    # the sequence mode little to average over.
    assert mpjpe['reflect-seq'] <= 0.9 * mpjpe['paper']
    assert rows['reflect-seq']['mrpe_scaled_mm'] <= 0.8 * rows['paper']['mrpe_scaled_mm']
    assert rows['reflect-seq']['normal_err_deg'] < 2.0
    assert rows['reflect-seq-height']['mrpe_mm'] < rows['reflect-seq']['mrpe_mm']
    assert all(r['frames'] == 16 and r['frames_skipped'] == 0 for r in rows.values())


def _window_inputs(body_model, scene):
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal)
    fitter.fit_sequence(observations_from_scene(scene), shape_first=0)
    return fitter, list(fitter._shape_buf), fitter.previous_state


@pytest.mark.parametrize('solver', ['analytic', 'differences'])
def test_shape_window_structured_jacobian_equals_dense(body_model, clean_scene, solver):
    """The window's Jacobian (analytic, or forward differences exploiting the frames'
    independence) against the dense differences of every column: central ones for the
    analytic Jacobian, the same forward ones for the structured differences."""
    import torch
    fitter, frames, state = _window_inputs(body_model, clean_scene)
    assert len(frames) == 4
    fitter.config = dict(fitter.config, solver=solver)
    x0, residual_fn, jacobian_fn = fitter._window_problem(frames, state)
    x0 = x0 + 0.01 * torch.randn(x0.shape, generator=torch.Generator().manual_seed(0),
                                 dtype=x0.dtype)
    r0 = residual_fn(x0[None])[0]
    h = 1e-6 * (1.0 + x0.abs())
    plus = residual_fn(x0[None].repeat(len(x0), 1) + torch.diag(h))
    if solver == 'analytic':
        minus = residual_fn(x0[None].repeat(len(x0), 1) - torch.diag(h))
        dense = ((plus - minus) / (2 * h[:, None])).T
    else:
        dense = ((plus - r0[None]) / h[:, None]).T
    # 10 betas + 4 plane + 6 per frame; 2 views x 25 keypoints x 2 per frame + priors.
    assert dense.shape == (4 * 100 + 1 + 10 + 3, 10 + 4 + 6 * 4)
    assert float((jacobian_fn(x0, r0) - dense).abs().max()) < 1e-6 * float(dense.abs().max())


def test_shape_windows_run_on_schedule_and_hand_over_a_consistent_state(body_model):
    s = make_scene(body_model, np.random.default_rng(5), frames=17, motion='arm_raises',
                   noise=EXACT)
    fitter = MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=s.plane_normal)
    results = fitter.fit_sequence(observations_from_scene(s), shape_first=0,
                                  backward=False)
    # config: first window once 3 frames are in, then every 10 frames; each solve runs
    # 2 steps a frame (at most 6), and a later frame starts from its result.
    assert [t for t, r in enumerate(results) if r.extras['shape_window']] == [2, 12]
    applied = [t for t, r in enumerate(results) if r.extras['shape_applied']]
    assert len(applied) == 2 and 3 < applied[0] <= 6 and 13 < applied[1] <= 16
    # Between applications beta is fixed; the rescaled warm start still fits the frames.
    betas = np.stack([r.real.betas for r in results])
    assert np.abs(betas[1:applied[0]] - betas[1]).max() == 0.0
    assert np.abs(betas[applied[0]:applied[1]] - betas[applied[0]]).max() == 0.0
    assert np.abs(betas[applied[0]] - betas[1]).max() > 0.0
    assert max(r.reproj_px_real for r in results) < 1.5
    assert max(r.reproj_px_mirror for r in results) < 1.5


def test_shape_first_fits_the_whole_sequence_with_one_beta(body_model, clean_scene):
    s = clean_scene
    fitter = MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=s.plane_normal)
    results = fitter.fit_sequence(observations_from_scene(s), shape_first=3)
    betas = np.stack([r.real.betas for r in results])
    assert np.abs(betas - betas[0]).max() == 0.0 and np.abs(betas[0]).max() > 0.0
    assert fitter.fixed_betas is None  # the fixed shape does not outlive the call


@pytest.mark.parametrize('half', [0, 2])
def test_backward_pass_keeps_the_pass_of_lower_windowed_cost(body_model, half):
    s = make_scene(body_model, np.random.default_rng(8), frames=8, motion='lunge')
    obs = observations_from_scene(s)
    fitter = MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=s.plane_normal)
    fitter.config['sequence_backward_window'] = half
    fitter.restart_checks = ()  # (as with a reverse pass, SequenceRun: the passes alike)
    forward = fitter.fit_sequence(obs, shape_first=0, backward=False)
    reverse = fitter.fit_sequence(obs[::-1], shape_first=0, backward=False)[::-1]
    both = fitter.fit_sequence(obs, shape_first=0, backward=True)
    cf = np.array([f.extras['cost'] for f in forward])
    cr = np.array([r.extras['cost'] for r in reverse])
    assert len(both) == 8
    for t, (f, r, b) in enumerate(zip(forward, reverse, both)):
        lo, hi = max(t - half, 0), t + half + 1
        expected = 'backward' if cr[lo:hi].sum() < cf[lo:hi].sum() else 'forward'
        assert b.extras['pass'] == expected
        assert b.extras['cost'] == pytest.approx((f if expected == 'forward' else r)
                                                 .extras['cost'])
    if half == 0:  # each frame alone: the lower of its two costs
        assert all(b.extras['cost'] == pytest.approx(min(f, r))
                   for b, f, r in zip(both, cf, cr))


def test_shape_pass_takes_the_last_window_alone(body_model):
    import torch
    s = make_scene(body_model, np.random.default_rng(5), frames=15, motion='arm_raises',
                   noise=EXACT)
    fitter = MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=s.plane_normal)
    betas = fitter.estimate_shape(observations_from_scene(s))
    # Windows start at frames 2 and 12; the second is still being solved when the pass
    # ends: it is completed, and its beta alone is the clip's (the stream's running mean
    # of both windows is not).
    assert fitter._window_job is None and fitter._shape_windows == 2
    assert torch.equal(betas, fitter._last_window_betas.float())
    assert not torch.allclose(betas, fitter.seq_betas, atol=1e-4)


def test_single_frame_mirror_hint_is_robust(body_model):
    """Without a normal prior the cold start takes the plane from the frame's own v0. On
    frame 8 of seed 5's default-noise clip the least-squares v0 it used to take was 45 deg
    off (noise, a swap, an outlier); the RANSAC one is within 2 deg, and the cold fit from
    it lands on the body."""
    s = make_scene(body_model, np.random.default_rng(5), frames=10)
    obs = observations_from_scene(s)[8]
    f = MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=None)
    assert metrics.normal_angle_deg(f._mirror_view_hint(obs), s.plane_normal) < 2.0
    res = f.fit_frame(obs)
    assert metrics.mpjpe(res.keypoints[None], s.kp3d[8:9]).mean() < 60.0


def _locking_fitter(body_model, frames):
    """An exact arm-raises clip and a reflect fitter whose stream locks beta at 15 frames."""
    from mirror_pose_ros.fitting.fitter import load_config
    s = make_scene(body_model, np.random.default_rng(5), frames=frames, motion='arm_raises',
                   noise=EXACT)
    cfg = load_config()
    cfg['shape_window'] = {**cfg['shape_window'], 'lock_after': 15}
    return s, MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=s.plane_normal,
                           config=cfg)


def test_shape_lock_fixes_the_last_window_beta_and_keeps_the_image(body_model):
    """lock_after 15: on frame 15 the window being solved (the second, started on frame 12)
    is completed and its beta alone, not the mean of the two windows, is the stream's from
    then on (windows stop); the warm start is rescaled about the camera
    centre by the stature ratio, so its root projects where it did (< 1e-3 px) and its
    keypoints within the proportion change (< 1 px); the fits stay on the data; reset
    unlocks."""
    import torch

    from mirror_pose_ros.geometry.camera import project
    s, f = _locking_fitter(body_model, 18)
    obs = observations_from_scene(s)
    for o in obs[:15]:
        f.fit_frame(o, f.previous_state)
    assert f.fixed_betas is None and f._window_job is not None
    before = f.previous_state
    names = ('betas', 'body_pose', 'global_orient', 'transl')
    out_before = body_model(**{k: before[k] for k in names})
    after, changed = f._lock_shape({k: v.clone() for k, v in before.items()})
    f.previous_state = after
    out_after = body_model(**{k: after[k] for k in names})
    K = torch.as_tensor(s.K, dtype=torch.float32)

    def shift(a, b):
        return float((project(a, K) - project(b, K)).abs().max())
    assert changed and shift(out_after.joints[:, :1], out_before.joints[:, :1]) < 1e-3
    assert shift(out_after.keypoints, out_before.keypoints) < 1.0
    assert torch.equal(f.fixed_betas, f._last_window_betas.float())
    assert abs(float(f.stature(f.fixed_betas)[0]) - float(f.stature(before['betas'])[0])) > 1e-4
    results = [f.fit_frame(o, f.previous_state) for o in obs[15:]]
    assert all(np.array_equal(r.real.betas, f.fixed_betas[0].numpy()) for r in results)
    assert not any(r.extras['shape_window'] for r in results)
    assert max(r.reproj_px_real for r in results) < 1.5
    f.reset()
    assert f.fixed_betas is None and not f._shape_locked


def test_match_scale_rescales_the_stream_and_then_holds_the_stature(body_model):
    """match_scale(1.1) after 8 frames: the stature x1.1 (within 1%: beta cannot scale a
    body exactly), the stream plane's offset x1.1, the warm start's root projected where it
    was (< 1e-3 px) and its keypoints within what beta cannot scale (2.3 px here; 1.2 px at
    5%); the stature is then held (height) while the stream's windows go on, the fits stay
    on the data and sit 10% farther; reset forgets the held stature."""
    import torch

    from mirror_pose_ros.geometry.camera import project
    s, f = _locking_fitter(body_model, 18)
    obs = observations_from_scene(s)
    free = [f.fit_frame(o, f.previous_state) for o in obs[:8]]
    stature, offset = float(f.stature(f.seq_betas.double())[0]), float(f.seq_plane[3])
    names = ('betas', 'body_pose', 'global_orient', 'transl')
    before = body_model(**{k: f.previous_state[k] for k in names})
    assert f.match_scale(1.1)
    after = body_model(**{k: f.previous_state[k] for k in names})
    K = torch.as_tensor(s.K, dtype=torch.float32)

    def shift(a, b):
        return float((project(a, K) - project(b, K)).abs().max())
    assert shift(after.joints[:, :1], before.joints[:, :1]) < 1e-3
    assert shift(after.keypoints, before.keypoints) < 3.0
    held = float(f.stature(f.seq_betas.double())[0])
    assert held == pytest.approx(1.1 * stature, rel=0.01)
    assert f.height == pytest.approx(held, abs=1e-6)
    assert float(f.seq_plane[3]) == pytest.approx(1.1 * offset, rel=1e-6)
    results = [f.fit_frame(o, f.previous_state) for o in obs[8:]]
    assert max(r.reproj_px_real for r in results) < 1.5
    assert abs(float(f.stature(f.seq_betas.double())[0]) - held) < 2e-3
    depth = np.mean([r.keypoints[8, 2] for r in results])
    free_depth = np.mean([r.keypoints[8, 2] for r in free])
    assert 1.07 < depth / free_depth < 1.13  # (the clip's person walks little)
    f.reset()
    assert f.height is None


def test_stream_plane_is_the_running_mean_of_the_fitted_planes(body_model, clean_scene):
    """extras['stream_plane'] (what pose_fitting publishes on fit/mirror_plane): the mean of
    the frames' fitted planes (unit normals, offsets), the normal renormalized; exact data
    puts it within 0.1 deg of the true normal and its offset within 3% (the scale follows
    the fitted stature, not observable from images: 1.7% off here)."""
    from mirror_pose_ros.fitting.fitter import load_config
    s = clean_scene
    cfg = load_config()
    cfg['shape_window'] = {'frames': 0}  # no window replaces the running mean here
    f = MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=s.plane_normal,
                     config=cfg)
    results = [f.fit_frame(o, f.previous_state) for o in observations_from_scene(s)]
    planes = np.array([[*(r.plane_normal / np.linalg.norm(r.plane_normal)), r.plane_offset]
                       for r in results]).mean(0)
    normal, offset = results[-1].extras['stream_plane']
    assert np.allclose(normal, planes[:3] / np.linalg.norm(planes[:3]), atol=1e-6)
    assert abs(offset - planes[3]) < 1e-5
    assert metrics.normal_angle_deg(normal, s.plane_normal) < 0.1
    assert abs(offset / s.plane_offset - 1.0) < 0.03


def test_stream_locks_beta_once_its_window_is_done(body_model):
    """Through fit_frame, lock_after 15 waits for the window being solved (started on
    frame 12, 2 steps a frame) instead of completing it in one frame: the lock lands on the
    first frame from 15 on with no window running, and beta is constant after it."""
    s, f = _locking_fitter(body_model, 20)
    assert f.shape_status() == ('none', None)
    results, locked_at, states = [], None, []
    for t, o in enumerate(observations_from_scene(s)):
        results.append(f.fit_frame(o, f.previous_state))
        states.append(f.shape_status()[0])  # what pose_fitting's diagnostics say
        if locked_at is None and f._shape_locked:
            locked_at = t
    assert locked_at is not None and 15 <= locked_at <= 18
    assert states == ['learning'] * locked_at + ['locked'] * (20 - locked_at)
    betas = np.stack([r.real.betas for r in results[locked_at:]])
    assert np.abs(betas - f.fixed_betas[0].numpy()).max() == 0.0
    assert max(r.reproj_px_real for r in results) < 1.5
    assert f.shape_status()[1] == pytest.approx(float(f.stature(f.fixed_betas.double())[0]))
    locked = f.fixed_betas.clone()
    f.reset()
    f.set_shape(locked)
    assert f.shape_status()[0] == 'fixed'


def test_normal_prior_arriving_while_a_shape_window_is_solved(body_model):
    """A live stream's first mirror/plane often arrives while the first shape window is
    being solved (a few steps a frame): the window keeps the residual layout it started
    with, instead of gaining the prior's 3 rows under the solver's cached residual (a
    RuntimeError 'size of tensor a (314) must match ... (311)' once), and the prior reaches
    the next window."""
    s = make_scene(body_model, np.random.default_rng(5), frames=24, motion='squat')
    config = load_config()
    config['shape_window'] = {**config['shape_window'], 'steps': 1}  # spread the solve
    fitter = MirrorFitter(body_model, Camera(s.K), 'reflect', config=config)
    obs = observations_from_scene(s)
    started, applied = None, []
    for i, o in enumerate(obs):
        res = fitter.fit_frame(o, fitter.previous_state)
        applied.append(res.extras['shape_applied'])
        if res.extras['shape_window'] and started is None:
            started = i
            fitter.normal_prior = np.asarray(s.plane_normal, dtype=np.float64)
    assert started is not None and started < len(obs) - 2
    assert any(applied[started + 1:])  # the window begun without the prior finished
    assert metrics.normal_angle_deg(res.plane_normal, s.plane_normal) < 2.0


def test_stage_schema_is_checked_when_the_config_is_read(tmp_path):
    """A schedule the fitter runs missing, or a stage with an unknown parameter or a bad
    budget: one ValueError naming it, when the file is read (not mid-fit)."""
    import yaml

    good = load_config()
    for change, message in (
            (lambda c: c['stages'].pop('reflect_warm'), 'stages.reflect_warm'),
            (lambda c: c['stages']['reflect'][0]['params'].append('wings'),
             r'stages.reflect\[0\]: params'),
            (lambda c: c['stages']['single'][1].update(iters=0), r'stages.single\[1\]: iters'),
            (lambda c: c['stages']['paper'][0].update(speed=3), r'stages.paper\[0\]: keys')):
        cfg = load_config()
        change(cfg)
        path = tmp_path / 'fitting.yaml'
        path.write_text(yaml.safe_dump(cfg))
        with pytest.raises(ValueError, match=message):
            load_config(path)
    assert load_config() == good  # the copies handed out are the callers' own


def test_a_stream_started_in_a_wrong_basin_restarts_early(body_model, monkeypatch):
    """Crowd bench seed 6, its third person: frame 0's cold start lands 105 mm PA-MPJPE
    off (a cold start of frame 3 or 10: 17-18 mm). Warm-started from it, with swaps made
    towards it, the stream stayed 75-125 mm off for 50 frames; the early-track check
    (config restart_checks) refits the frame cold, scores both on its detections alone,
    and restarts from the cold fit. (The epipolar veto on such swaps also gets it out:
    it is turned off for the first two runs, to test the check on its own.)"""
    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.fitting.tracking import PAIR_A, Tracking
    from mirror_pose_ros.synth.crowd import make_crowd
    # (unoccluded: the scene as written, before synth/occlusion.py)
    crowd = make_crowd(body_model, np.random.default_rng(6), people=3, frames=60,
                       noise=NoiseConfig(hidden_drop=0.0))
    obs = _crowd_stream(crowd, 2, 12)
    veto = Tracking._views_agree_as_labelled
    pa = {}  # frame 0, 1, 2 ... with the veto: 105, 54, 25, 20, 13 ...
    for name, checks, vetoed in (('none', [], False), ('checks', [3, 10], False),
                                 ('veto', [], True)):
        monkeypatch.setattr(Tracking, '_views_agree_as_labelled', veto if vetoed else
                            lambda self, real, mirror, v0: np.zeros(len(PAIR_A), bool))
        cfg = load_config()
        cfg['restart_checks'] = checks
        fitter = MirrorFitter(body_model, Camera(crowd.scene.K), 'reflect',
                              normal_prior=crowd.scene.plane_normal, config=cfg)
        res = []
        for o in obs:
            res.append(fitter.fit_frame(o, fitter.previous_state))
        pa[name] = [float(metrics.pa_mpjpe(r.keypoints[None], crowd.kp3d[2, t][None])[0])
                    for t, r in enumerate(res)]
    assert pa['none'][0] > 80 and min(pa['none'][3:]) > 60   # the basin is kept
    assert max(pa['checks'][3:]) < 35                          # restarted at frame 3
    assert max(pa['veto'][3:]) < 35                            # out by frame 3


def test_a_stream_started_in_a_wrong_basin_is_checked_from_frame_1(body_model):
    """Crowd bench seed 3 (occluded), its first person: frame 0 sees the left elbow in the
    real view only and the left wrist in the reflection only, and the cold start puts the
    arm 300-600 mm off with 2-3 px residuals in both views (PA-MPJPE 65 mm here, 122 on the
    bench's estimated normal). Checked from frame 3 on (restart_checks [3, 10]) the stream
    stays there through frame 3; with a scene's checks (config scene_restart_checks, a
    crowd's tracks) from frame 1 it restarts from that frame's cold start, is checked
    again, and is out by frame 2."""
    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.synth.crowd import make_crowd
    crowd = make_crowd(body_model, np.random.default_rng(3), people=3, frames=60)
    obs = _crowd_stream(crowd, 0, 4)
    default = tuple(load_config()['scene_restart_checks'])
    pa = {}
    for checks in ((3, 10), default):
        cfg = load_config()
        cfg['restart_checks'] = list(checks)
        fitter = MirrorFitter(body_model, Camera(crowd.scene.K), 'reflect',
                              normal_prior=crowd.scene.plane_normal, config=cfg)
        res = [fitter.fit_frame(o, fitter.previous_state) for o in obs]
        pa[checks] = [float(metrics.pa_mpjpe(r.keypoints[None], crowd.kp3d[0, t][None])[0])
                      for t, r in enumerate(res)]
    late, early = pa[(3, 10)], pa[default]
    assert default[0] == 1 and min(late) > 60, late  # the basin kept through frame 3
    assert early[0] == late[0] and early[2] < 35 and early[3] < 20, early


def test_a_detector_swap_at_the_cold_start_is_not_carried_on(body_model, monkeypatch):
    """Crowd bench seed 3, its second person: frame 0's reflection has its arms swapped by
    the detector while the real view misses the left arm, so the cold start lands 131 mm
    PA-MPJPE off with the arm swapped in the mirror view. Frames 1-15 are detected right,
    but the warm start "corrected" them towards its own swapped arm (116-142 mm for 16
    frames). A swap the two views' epipolar geometry contradicts is no longer made."""
    from mirror_pose_ros.eval import metrics
    from mirror_pose_ros.fitting.tracking import PAIR_A, Tracking
    from mirror_pose_ros.synth.crowd import make_crowd
    # (unoccluded: the scene as written, before synth/occlusion.py)
    crowd = make_crowd(body_model, np.random.default_rng(3), people=3, frames=60,
                       noise=NoiseConfig(hidden_drop=0.0))
    obs = _crowd_stream(crowd, 1, 6)

    def run():
        cfg = load_config()
        cfg['restart_checks'] = []        # the warm start alone
        for stage in cfg['stages']['reflect']:  # the cold start run to its iterations, as
            stage.pop('rel_tol', None)          # when the case was found (its arm's basin)
        fitter = MirrorFitter(body_model, Camera(crowd.scene.K), 'reflect',
                              normal_prior=crowd.scene.plane_normal, config=cfg)
        res = [fitter.fit_frame(o, fitter.previous_state) for o in obs]
        return [float(metrics.pa_mpjpe(r.keypoints[None], crowd.kp3d[1, t][None])[0])
                for t, r in enumerate(res)], [r.extras['swaps_corrected'] for r in res]
    pa, swaps = run()
    assert pa[0] > 100                    # the cold start's wrong basin
    assert max(pa[2:]) < 35 and sum(swaps[1:]) == 0
    monkeypatch.setattr(Tracking, '_views_agree_as_labelled',
                        lambda self, real, mirror, v0: np.zeros(len(PAIR_A), bool))
    pa, swaps = run()                     # without the check: "corrected" into the basin
    assert min(pa[1:]) > 100 and min(swaps[1:]) >= 1


def test_the_views_agree_as_labelled_unless_a_pair_is_swapped_in_one(body_model):
    """A clean body seen in both views (scene seed 1): its wrists, as labelled, meet on
    the mirror's epipolar lines (0 px) and swapped in one view they do not (65 and 85 px,
    the gate 17 px): a swap towards a previous fit is vetoed. With the reflection's wrists
    swapped, or unseen, it is not. Seed 0's wrists meet either way (0 px / 3-4 px): no
    veto, the previous fit decides."""
    from mirror_pose_ros.body.keypoints import BODY25
    from mirror_pose_ros.fitting.tracking import FLIP25_PAIRS
    lw, rw = BODY25.index('left_wrist'), BODY25.index('right_wrist')
    wrists = FLIP25_PAIRS.index((min(lw, rw), max(lw, rw)))

    def views(seed):
        scene = make_scene(body_model, np.random.default_rng(seed), frames=1, noise=EXACT)
        fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                              normal_prior=scene.plane_normal, config=load_config())
        return (fitter, scene.kp2d[0].copy(), scene.mirror_kp2d[0].copy(),
                scene.K @ scene.plane_normal)
    fitter, real, mirror, v0 = views(0)
    assert not fitter._views_agree_as_labelled(real, mirror, v0)[wrists]
    fitter, real, mirror, v0 = views(1)
    assert fitter._views_agree_as_labelled(real, mirror, v0)[wrists]
    swapped = mirror.copy()
    swapped[[lw, rw]] = swapped[[rw, lw]]
    assert not fitter._views_agree_as_labelled(real, swapped, v0)[wrists]
    unseen = mirror.copy()
    unseen[[lw, rw], 2] = 0.0
    assert not fitter._views_agree_as_labelled(real, unseen, v0)[wrists]


def test_a_warm_start_across_a_changed_pairing_starts_cold(body_model):
    """Crowd bench seed 9 (2 people): on frame 0 the pairing gave the first person the
    second one's reflection (their v0 unknown yet), on frame 1 their own. Warm-started
    across the change, the fit kept frame 0's plane (14-18 deg off) and its mirror view
    199 px off: 168 mm PA-MPJPE. The reflection lies far from the warm start's
    projection, so frame 1 starts cold: 27 mm."""
    from mirror_pose_ros.synth.crowd import make_crowd
    # (unoccluded: the scene as written, before synth/occlusion.py)
    crowd = make_crowd(body_model, np.random.default_rng(9), people=2, frames=60,
                       noise=NoiseConfig(hidden_drop=0.0))
    wrong, right = _crowd_stream(crowd, 0, 1, mirror_of=1)[0], _crowd_stream(crowd, 0, 2)[1]
    pa, jumped = {}, {}
    for factor in (0.0, 0.3):
        cfg = load_config()
        cfg['jump_factor'] = factor
        cfg['restart_checks'] = []  # (the check at frame 1 gets it out too: the jump alone)
        fitter = MirrorFitter(body_model, Camera(crowd.scene.K), 'reflect',
                              normal_prior=crowd.scene.plane_normal, config=cfg)
        fitter.fit_frame(wrong)
        res = fitter.fit_frame(right, fitter.previous_state)
        pa[factor] = float(metrics.pa_mpjpe(res.keypoints[None], crowd.kp3d[0, 1][None])[0])
        jumped[factor] = res.extras['jumped']
    assert not jumped[0.0] and pa[0.0] > 100
    assert jumped[0.3] and pa[0.3] < 40


def test_fast_motion_is_not_taken_for_a_changed_pairing(body_model):
    """Every 4th frame of a jumping jack (7.5 fps: wrists move up to 96 px a frame, a
    body 494 px tall) at the default noise, swaps and outliers included: every frame
    warm-started, none taken for a changed pairing (the threshold: a median offset of
    0.3 x 494 = 150 px; another person's reflection lies hundreds of px away)."""
    scene = make_scene(body_model, np.random.default_rng(1), frames=160, motion='jumping_jack')
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal, config=load_config())
    obs = observations_from_scene(scene)[::4]
    jumped = [fitter.fit_frame(o, fitter.previous_state).extras['jumped'] for o in obs]
    assert len(jumped) == 40 and not any(jumped)
    # Nor is a reflection relabelled left for right as a whole (a pairing's relabelling:
    # swaps to undo, crowd seed 3's frame 40), unlike someone else's, 1 m to the side.
    from mirror_pose_ros.body.keypoints import FLIP
    pred = fitter._predict_2d(fitter.previous_state)
    relabelled = Observation(real=obs[-1].real, mirror=obs[-1].mirror[FLIP['body25']],
                             image_size=obs[-1].image_size)
    assert not fitter._jumped(relabelled, pred)
    aside = obs[-1].mirror.copy()
    aside[:, 0] += 1.0 * scene.K[0, 0] / scene.mirror_kp3d[-1, :, 2].mean()
    assert fitter._jumped(Observation(real=obs[-1].real, mirror=aside,
                                      image_size=obs[-1].image_size), pred)


def test_an_early_check_prefers_the_fit_that_explains_what_a_view_missed(body_model,
                                                                          monkeypatch):
    """Crowd bench seed 8 (2 people), the second person: the left arm is seen in the
    mirror only (out of the real image). Frame 0's cold start put it in the real image
    instead, at the same cost (130-160 mm PA-MPJPE); the check at frame 3 finds a cold
    start of 22 mm costing a little less, not half. Its arm is where the real view would
    not see it; the warm fit's is not (2 unexplained misses): it restarts from the cold
    start."""
    from mirror_pose_ros.fitting.tracking import Tracking
    from mirror_pose_ros.synth.crowd import make_crowd
    # (unoccluded: the scene as written, before synth/occlusion.py)
    crowd = make_crowd(body_model, np.random.default_rng(8), people=2, frames=60,
                       noise=NoiseConfig(hidden_drop=0.0))
    obs = _crowd_stream(crowd, 1, 6)

    def run():
        cfg = load_config()
        cfg['restart_checks'] = [3, 10]  # (the check at 3 as when the case was found)
        fitter = MirrorFitter(body_model, Camera(crowd.scene.K), 'reflect',
                              normal_prior=crowd.scene.plane_normal, config=cfg)
        res = [fitter.fit_frame(o, fitter.previous_state) for o in obs]
        return [float(metrics.pa_mpjpe(r.keypoints[None], crowd.kp3d[1, t][None])[0])
                for t, r in enumerate(res)], [r.extras['reinitialized'] for r in res]
    pa, restarted = run()
    assert min(pa[:3]) > 100 and restarted[3] and max(pa[3:]) < 35
    monkeypatch.setattr(Tracking, '_unexplained_misses', lambda self, obs, state: 0)
    pa, restarted = run()
    assert not any(restarted) and min(pa[3:5]) > 60


def _crowd_stream(crowd, person, frames, mirror_of=None):
    """Observations of one person of a synthetic crowd over its first ``frames`` frames:
    their detection and their reflection's (another person's with ``mirror_of``)."""
    obs = []
    for t in range(frames):
        f, truth = crowd.frames[t], crowd.truth[t]
        m = person if mirror_of is None else mirror_of
        obs.append(Observation(real=f[truth.index((person, 0))], mirror=f[truth.index((m, 1))],
                               image_size=crowd.scene.image_size, stamp=t / 30.0,
                               frame=f'{t:06d}'))
    return obs



def test_a_cost_spike_without_a_cold_start_keeps_the_warm_fit(body_model, clean_scene):
    """A warm frame whose cost spikes is refitted cold; where no cold start can be made (no
    keypoint seen in both views to triangulate), the warm fit stands and the stream goes
    on warm. (Before, the cold start's ValueError cost the frame and the warm start:
    crowd seed 22's track came back from a cold start 261 mm off.)"""
    from mirror_pose_ros.body.keypoints import FLIP
    s = clean_scene
    fitter = MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=s.plane_normal)
    obs = observations_from_scene(s)
    for o in obs[:3]:
        fitter.fit_frame(o, fitter.previous_state)
    seen = np.arange(25) < 13                       # the real view: joints 0-12 only
    real, mirror = s.kp2d[3].copy(), s.mirror_kp2d[3].copy()
    real[~seen, 2] = 0.0
    real[seen, 0] += 60.0                           # 60 px off: the cost spikes
    mirror[seen[np.array(FLIP['body25'])], 2] = 0.0  # the reflection: the other joints
    both = (real[:, 2] > 0) & (mirror[np.array(FLIP['body25']), 2] > 0)
    assert not both.any() and (mirror[:, 2] > 0).sum() == 12
    odd = Observation(real=real, mirror=mirror, image_size=s.image_size)
    with pytest.raises(ValueError, match='both views'):
        MirrorFitter(body_model, Camera(s.K), 'reflect',
                     normal_prior=s.plane_normal).fit_frame(odd)   # cold: no triangulation
    costs = list(fitter._recent_costs)
    res = fitter.fit_frame(odd, fitter.previous_state)
    assert res.extras['cost'] > 10 * np.median(costs)  # a spike: the cold start was tried
    assert not res.extras['reinitialized'] and fitter.previous_state is not None
    after = fitter.fit_frame(obs[3], fitter.previous_state)
    # The body held on the odd frame (50 mm here: half its joints 60 px off) and the next
    # frame fits (30 mm; a lost track is 100+)
    assert metrics.pa_mpjpe(res.keypoints[None], s.kp3d[3:4])[0] < 80.0
    assert metrics.pa_mpjpe(after.keypoints[None], s.kp3d[3:4])[0] < 40.0


def _facing(kp):
    """The torso's normal (3,) of BODY_25 keypoints (25, 3)."""
    n = np.cross(kp[5] - kp[8], kp[2] - kp[8])
    return n / np.linalg.norm(n)


def test_a_cold_start_from_the_legs_alone_tries_them_turned_round(body_model, monkeypatch):
    """Crowd seed 9 (3 people, occlusion), person 2, frame 0: their back to the camera,
    every keypoint of the person seen but the reflection's upper body hidden by someone
    (its legs and one arm seen). With no torso in both views, the root comes from the legs
    alone, whose stride faced it 133 deg off (PA-MPJPE 110 mm). The legs' alignment
    turned round is tried too, and the real view's upper body picks it: within 30 deg."""
    from mirror_pose_ros.eval.crowd import alone
    from mirror_pose_ros.fitting.cold_start import ColdStart
    from mirror_pose_ros.synth.crowd import make_crowd
    crowd = alone(make_crowd(body_model, np.random.default_rng(9), people=3, frames=60), 2)
    views = dict(zip(crowd.truth[0], crowd.frames[0]))
    real, mirror = views[(2, 0)], views[(2, 1)]
    from mirror_pose_ros.fitting.fast import FLIP25
    from mirror_pose_ros.fitting.init import TORSO
    assert (real[TORSO, 2] > 0).all() and (mirror[FLIP25][TORSO, 2] > 0).sum() < 3
    obs = Observation(real=real, mirror=mirror, image_size=crowd.scene.image_size,
                      stamp=0.0, frame='0')
    truth = crowd.kp3d[2, 0]

    def cold():
        f = MirrorFitter(body_model, Camera(crowd.scene.K), 'reflect',
                         normal_prior=crowd.scene.plane_normal)
        res = f.fit_frame(obs)
        angle = np.degrees(np.arccos(np.clip(_facing(res.keypoints) @ _facing(truth), -1, 1)))
        return angle, float(metrics.pa_mpjpe(res.keypoints[None], truth[None])[0])
    angle, pa = cold()
    assert angle < 30 and pa < 50
    monkeypatch.setattr(ColdStart, '_weak_root_alternatives', lambda self, *a: [])
    angle, pa = cold()
    assert angle > 90 and pa > 80


def test_a_reflection_seen_by_its_head_and_shoulders_tries_the_upright_facings(
        body_model, monkeypatch):
    """Crowd seed 8 (4 people, occlusion), person 0, frame 21: the reflection is seen by its
    head, neck and shoulders and one knee, so the torso's alignment rests on the neck and
    shoulders, a line: the rotation about it is free. In the crowd it ended with the real
    view's median reprojection error over 80 px (PA-MPJPE ~320 mm); on its own, at 3 px
    and 106 mm or at 87 px and 340 mm, by the last digits of the arithmetic. The four
    upright facings are tried too: one of them explains both views at under half the
    cost, and is kept (3 px, 92 mm, the same in every run)."""
    from mirror_pose_ros.eval.crowd import alone
    from mirror_pose_ros.fitting.cold_start import ColdStart
    from mirror_pose_ros.synth.crowd import make_crowd
    crowd = alone(make_crowd(body_model, np.random.default_rng(8), people=4, frames=60), 0)
    views = dict(zip(crowd.truth[21], crowd.frames[21]))
    obs = Observation(real=views[(0, 0)], mirror=views[(0, 1)],
                      image_size=crowd.scene.image_size, stamp=0.0, frame='21')
    kept, choose = [], ColdStart._kept_or_alternative

    def spy(self, state, data, form, margin=0.5):
        kept.append(choose(self, state, data, form, margin))
        return kept[-1]
    monkeypatch.setattr(ColdStart, '_kept_or_alternative', spy)
    f = MirrorFitter(body_model, Camera(crowd.scene.K), 'reflect',
                     normal_prior=crowd.scene.plane_normal)
    res = f.fit_frame(obs)
    assert len(kept) == 1 and kept[0] >= 1          # an upright facing, not the line's
    assert res.reproj_px_real < 10
    # (the kept facing 92 mm; the wrong basin 106 mm, which this bound tells apart)
    assert metrics.pa_mpjpe(res.keypoints[None], crowd.kp3d[0, 21][None])[0] < 99


@pytest.mark.parametrize('budget', [False, True])
def test_a_spike_refit_waits_for_the_live_frame_budget_five_frames_at_most(body_model,
                                                                          budget):
    """A cost spike (the recent costs made 1000x smaller than this frame's) asks for a cold
    start. With a live stream's gate saying the frame budget holds none, the warm fit
    stands and the cold start is put off, 5 frames in a row at most (60 fps never holds
    one); with the budget there it runs at once."""
    s = make_scene(body_model, np.random.default_rng(8), frames=14, motion='squat')
    f = MirrorFitter(body_model, Camera(s.K), 'reflect', normal_prior=s.plane_normal)
    f.restart_checks = ()  # (the gate under test, not the early-track checks)
    f.restart_gate = lambda fitter: budget
    obs = observations_from_scene(s)
    for o in obs[:6]:
        f.fit_frame(o, f.previous_state)
    cold = []
    solve = f._solve
    f._solve = lambda o, data, previous: (cold.append(previous is None),
                                          solve(o, data, previous))[1]
    refitted = []
    for o in obs[6:13]:
        cost = float(np.median(f._recent_costs))
        f._recent_costs.clear()
        f._recent_costs.extend([cost * 1e-3] * 5)  # this frame is a spike against them
        res = f.fit_frame(o, f.previous_state)
        refitted.append(sum(cold))
        cold.clear()
    if budget:
        assert refitted == [1] * 7  # a cold start on every spike
    else:
        assert refitted == [0, 0, 0, 0, 0, 1, 0]  # put off 5 times, then run anyway
    assert res.reproj_px_real < 10.0

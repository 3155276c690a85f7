"""The live session without ROS: held observations, stamped calibration, refusals, resets
and the shape policies, as the pose_fitting node drives it."""

import numpy as np
import pytest
import torch

from mirror_pose_ros.fitting.fitter import observations_from_scene
from mirror_pose_ros.live.session import LiveSession, SessionParams
from mirror_pose_ros.synth.scene import make_scene
from mirror_pose_ros.types import Camera

P = 1 / 30


@pytest.fixture(scope='module')
def scene(body_model):
    return make_scene(body_model, np.random.default_rng(21), frames=24, motion='squat')


def stream(session, scene, frames, t0=100.0, start=0):
    """Feed frames start.. as a live camera would (received and fitted 10 ms after their
    stamps); returns the events per frame."""
    out = []
    for i in range(start, start + frames):
        o = observations_from_scene(scene)[i % scene.frames]
        t = t0 + i * P
        out.append(session.on_observation([o.real, o.mirror], t, t + 0.01, t + 0.01, tag=i))
    return out


def kinds(events):
    return [e.kind for e in events if e.kind != 'info']


def ready_session(body_model, scene, **params):
    """A per-frame-shape session with the scene's camera and plane from stamp 0."""
    s = LiveSession(body_model, SessionParams(shape='per_frame', **params))
    s.on_camera(Camera(scene.K), scene.image_size, 0.0, 0.0)
    s.on_plane(scene.plane_normal, 0.0, 0.0)
    return s


def test_observations_before_the_camera_are_held_then_fitted(body_model, scene):
    s = LiveSession(body_model, SessionParams(shape='per_frame'))
    held = stream(s, scene, 3)
    assert [kinds(e) for e in held] == [['queued']] * 3
    # no plane yet: nothing fitted, all held (fitted 0.5 s later by tick, or with a plane)
    assert kinds(s.on_camera(Camera(scene.K), scene.image_size, now=100.2, stamp=100.0)) == []
    assert len(s.waiting) == 3
    assert s.tick(100.3) == [] and len(s.waiting) == 3
    flushed = s.tick(100.8)
    assert [e.tag for e in flushed if e.kind in ('fitted', 'warn')] == [0, 1, 2]
    assert not s.waiting


def test_a_plane_applies_from_its_stamped_frame(body_model, scene):
    s = LiveSession(body_model, SessionParams(shape='per_frame', skip_stale=False))
    s.on_camera(Camera(scene.K), scene.image_size, now=99.0, stamp=99.0)
    s.on_plane(scene.plane_normal, now=99.0, stamp=99.0)  # before any fit: at once
    assert np.allclose(s.fitter.normal_prior, scene.plane_normal)
    assert all(kinds(e) == ['fitted'] for e in stream(s, scene, 3))
    tilted = scene.plane_normal + np.array([0.03, 0.0, 0.0])
    tilted /= np.linalg.norm(tilted)
    s.on_plane(tilted, now=100.1, stamp=100 + 2 * P)  # due at stamp >= 100.0667 + 0.2
    stream(s, scene, 5, start=3)                       # frames 3-7: up to 100.233
    assert np.allclose(s.fitter.normal_prior, scene.plane_normal)
    stream(s, scene, 2, start=8)                       # frame 8 at 100.267: due
    assert np.allclose(s.fitter.normal_prior, tilted)


def test_refusals_name_the_field_and_the_stream_goes_on(body_model, scene):
    s = LiveSession(body_model, SessionParams(shape='per_frame', skip_stale=False))
    s.on_camera(Camera(scene.K), scene.image_size, now=99.0, stamp=99.0)
    o = observations_from_scene(scene)[0]
    bad = o.real.copy()
    bad[3, 0] = np.nan  # (a confidence of 2.0 is clamped to 1 and fitted: validation.py)
    (e,) = s.on_observation([bad, o.mirror], 100.0, 100.01, 100.01, tag='x')
    assert e.kind == 'warn' and e.tag == 'x' and \
        e.message.startswith('observation dropped: keypoints: contains NaN or inf (nan at '
                             'joint 3, x)')
    (e,) = s.on_observation([o.real], 100.01, 100.02, 100.02)
    assert e.kind == 'warn' and 'holds 2 people' in e.message
    assert kinds(stream(s, scene, 1, t0=100.05)[0]) == ['fitted']
    assert s.dropped == 2 and s.frames == 1


def test_a_gap_restarts_the_stream(body_model, scene):
    s = LiveSession(body_model, SessionParams(shape='per_frame', skip_stale=False))
    s.on_camera(Camera(scene.K), scene.image_size, now=99.0, stamp=99.0)
    stream(s, scene, 4)
    assert s.timing.period == pytest.approx(P)
    stream(s, scene, 1, t0=103.0, start=4)  # 2.9 s later
    assert s.timing.period is None and s.fitter.seq_count == 1  # a fresh stream


def test_windows_policy_locks_beta_after_its_frames(body_model, scene):
    s = LiveSession(body_model, SessionParams(shape='windows', shape_frames=6,
                                              skip_stale=False))
    s.on_camera(Camera(scene.K), scene.image_size, now=99.0, stamp=99.0)
    s.on_plane(scene.plane_normal, now=99.0, stamp=99.0)
    states = [e[-1].values['shape'] for e in stream(s, scene, 12)]
    assert states[0] == 'learning' and states[-1] == 'locked'
    assert 'learning' not in states[states.index('locked'):]


class FakeWorker:
    """The shape worker's interface, answering a fixed beta at once."""

    def __init__(self, betas):
        self.betas, self.sent, self.cancelled = betas, 0, 0

    def begin(self, fitter):
        self.sent = 0

    def add(self, fitter, obs):
        self.sent += 1

    def end(self):
        pass

    def result(self, timeout=0.0):
        return self.betas

    def cancel(self):
        self.cancelled += 1

    def close(self):
        pass


def test_worker_policy_adopts_the_workers_beta_at_its_due_frame(body_model, scene):
    betas = np.zeros((1, 10))
    betas[0, 0] = 1.5
    worker = FakeWorker(betas)
    s = LiveSession(body_model, SessionParams(shape='worker', shape_frames=4,
                                              shape_delay_s=0.1, skip_stale=False),
                    worker=worker)
    s.on_camera(Camera(scene.K), scene.image_size, now=99.0, stamp=99.0)
    s.on_plane(scene.plane_normal, now=99.0, stamp=99.0)
    events = stream(s, scene, 10)
    assert worker.sent == 4
    # the 4th frame (stamp 100.1) + 0.1 s: the frame stamped 100.2 (frame 6) adopts it
    shapes = [e[-1].values['shape'] for e in events]
    assert shapes[:6] == ['learning'] * 6 and shapes[6:] == ['locked'] * 4
    assert any('beta locked: stature' in e.message for e in events[6])
    expect = float(s.fitter.stature(torch.as_tensor(betas))[0])
    assert float(events[-1][-1].values['stature_m']) == pytest.approx(expect, abs=1e-3)


def test_worker_policy_without_a_worker_falls_back_to_the_windows(body_model):
    s = LiveSession(body_model, SessionParams(shape='worker'), worker=None,
                    worker_error='no fork')
    assert s.shape is None and 'no shape worker (no fork)' in s.startup[0].message
    with pytest.raises(ValueError, match='shape policy'):
        SessionParams(shape='sometimes')


def test_late_frames_are_fitted_in_the_first_second_and_skipped_after(body_model, scene):
    """skip_stale: a frame 0.2 s late (6 frame intervals) is skipped once the stream has run
    for catch_up_s (1 s), but fitted before that (the cold start makes the first frames
    late; skipping them lost frames of every stream's first second)."""
    s = ready_session(body_model, scene)
    obs = observations_from_scene(scene)
    verdicts = {}
    for i in range(45):
        o = obs[i % scene.frames]
        t = 100.0 + i * P
        late = 0.2 if i in (12, 40) else 0.01
        events = s.on_observation([o.real, o.mirror], t, t + late, t + late, tag=i)
        verdicts[i] = kinds(events)
    assert verdicts[12] == ['fitted']  # 0.4 s in: caught up, not skipped
    assert verdicts[40] == ['warn']    # 1.33 s in: stale, skipped
    assert all(verdicts[i] == ['fitted'] for i in range(45) if i not in (12, 40))


def test_a_backlog_that_outlasts_the_first_second_is_fitted_until_it_is_gone(body_model,
                                                                           scene):
    """The start's backlog drains by 10 ms a frame from 0.45 s: frames are stale (over 1.5
    intervals, 50 ms, late) until frame 40 (1.33 s), past catch_up_s, and fitted, not
    skipped; frame 44 is on time, the grace is over, and a frame 0.2 s late (frame 55) is
    skipped. With catch_up_max_s at catch_up_s (the grace on the clock alone) frames 30-39
    are skipped. (The backlog here is imposed, not what the fits cost: the first second's
    deadline, tested below, is off.)"""
    def run(catch_up_max_s):
        s = ready_session(body_model, scene, catch_up_max_s=catch_up_max_s,
                          catch_up_deadline=False)
        obs = observations_from_scene(scene)
        out = {}
        for i in range(60):
            o = obs[i % scene.frames]
            t = 100.0 + i * P
            late = 0.2 if i == 55 else max(0.45 - 0.01 * i, 0.0)
            out[i] = kinds(s.on_observation([o.real, o.mirror], t, t + 0.005,
                                            t + 0.005 + late, tag=i))
        return out
    kept = run(3.0)
    assert all(kept[i] == ['fitted'] for i in range(60) if i != 55), kept
    assert kept[55] == ['warn']
    clock = run(1.0)
    assert [i for i in range(60) if clock[i] == ['warn']] == list(range(30, 40)) + [55]


def _queued_stream(session, scene, cost_s, first_s, frames=60):
    """Frames at 30 fps through one fitting queue whose fits cost ``cost_s`` each
    (``first_s`` the first: the cold starts) on the session's clock, a skipped frame
    nothing: each frame is handed over when it has arrived and the one before is done.
    Returns {frame: (event kinds, latency s when done)}."""
    clock = [0.0]
    session.clock = lambda: clock[0]
    fit = session.fitter.fit_frame

    def costed(*args, **kw):
        clock[0] += first_s if session.frames == 0 else cost_s
        return fit(*args, **kw)
    session.fitter.fit_frame = costed
    obs = observations_from_scene(scene)
    free, out = 100.0, {}
    for i in range(frames):
        o, t = obs[i % scene.frames], 100.0 + i * P
        start = max(t + 0.005, free)
        before = clock[0]
        kinds_i = kinds(session.on_observation([o.real, o.mirror], t, t + 0.005, start,
                                               tag=i))
        free = start + (clock[0] - before)
        out[i] = (kinds_i, free - t)
    return out


@pytest.mark.parametrize('deadline', [True, False])
def test_a_backlog_that_would_outlast_the_first_second_is_cut_within_it(body_model, scene,
                                                                         deadline):
    """A crowd's start: cold starts of 0.45 s, then 25 ms a frame (8 ms of slack in a 33 ms
    interval: the backlog would take 56 frames to drain). With the deadline, late frames
    of the first second are skipped (3 in a row at most) until the rest can catch up by
    1 s: every frame from
    1 s on is fitted within 2 intervals (66 ms) of its stamp. Without it, the first
    second's frames are all fitted and the frames after it come out 0.17-0.2 s late."""
    s = ready_session(body_model, scene, catch_up_deadline=deadline)
    out = _queued_stream(s, scene, cost_s=0.025, first_s=0.45)
    after = [i for i in out if i >= 30]
    early_skips = [i for i in out if i < 30 and out[i][0] == ['warn']]
    if deadline:
        assert all(out[i][0] == ['fitted'] for i in after)
        assert max(out[i][1] for i in after) < 2 * P
        # (the 0.45 s less 27 frames' slack of 8 ms, to within an interval: 7 frames),
        # never more than 3 in a row (the warm start would be too far behind)
        assert 4 <= len(early_skips) <= 10, early_skips
        assert not any({i + 1, i + 2, i + 3} <= set(early_skips) for i in early_skips)
    else:
        assert early_skips == []
        assert all(out[i][0] == ['fitted'] for i in range(30, 45))
        assert min(out[i][1] for i in range(30, 35)) > 0.15


def test_one_streams_cold_start_is_fitted_whole_within_the_first_second(body_model, scene):
    """One person: a cold start of 60 ms and 5 ms a frame drain in 3 frames; nothing is
    skipped (the 30 fps demo's 300 of 300)."""
    s = ready_session(body_model, scene)
    out = _queued_stream(s, scene, cost_s=0.005, first_s=0.06)
    assert all(k == ['fitted'] for k, _ in out.values())
    assert max(out[i][1] for i in range(5, 60)) < P


@pytest.mark.parametrize('period, late_until, checks', [
    (1 / 30, 0, 2),     # on time, a cold start fits the frame budget: checks at 3 and 10
    (1 / 30, 8, 2),     # frames 0-7 late: the check due at 3 waits for frame 8
    (1 / 60, 0, 0)])    # 60 fps: a cold start (50 ms) would make the next frames stale
def test_early_track_checks_run_on_time_and_where_a_cold_start_fits(body_model, scene,
                                                                    period, late_until,
                                                                    checks):
    s = ready_session(body_model, scene)
    # A fit takes no time on the session's clock: the lateness is the stream's alone (the
    # real clock made a warm fit over ~17 ms on a busy machine skip the check under test).
    s.clock = lambda: 0.0
    s.fitter.restart_checks = (3, 10)  # (the gate under test, not the config's schedule)
    s.fitter.cold_ms = 50.0  # (what a cold start takes here, not measured in the test)
    ran = []
    check = s.fitter._maybe_restart

    def counted(*args):
        ran.append(s.fitter.seq_count)
        out = check(*args)
        s.fitter.cold_ms = 50.0
        return out
    s.fitter._maybe_restart = counted
    obs = observations_from_scene(scene)
    for i in range(12):
        o = obs[i]
        t = 100.0 + i * period
        late = 0.15 if i < late_until else 0.005
        s.on_observation([o.real, o.mirror], t, t + 0.005, t + late, tag=i)
        s.fitter.cold_ms = 50.0
    assert len(ran) == checks, ran
    if late_until:
        assert ran[0] == late_until  # (the seq_count when it ran: the frame's index)


@pytest.mark.parametrize('late, checks', [
    (0.0, 2),    # on time: 0 + 60 ms / 33.3 ms = 1.8 intervals, within 0.8 x 2.5 = 2.0
    (0.4, 0)])   # 0.4 intervals late (still "on time"): 2.2, the next frame would be stale
def test_an_early_track_check_counts_how_late_its_frame_already_is(body_model, scene, late,
                                                                    checks):
    """A cold start of 60 ms fits 30 fps's budget (67 ms) from a frame that is on time, not
    from one already 0.4 frame intervals late (the 3-person demo lost a frame so)."""
    s = ready_session(body_model, scene)
    # A fit takes no time on the session's clock: the lateness is the stream's alone (the
    # real clock made a warm fit over ~17 ms on a busy machine skip the check under test).
    s.clock = lambda: 0.0
    s.fitter.restart_checks = (3, 10)  # (the gate under test, not the config's schedule)
    s.clock = lambda: 0.0  # (the fit's own time left out: only the stamps' lateness)
    ran = []
    check = s.fitter._maybe_restart

    def counted(*args):
        ran.append(s.fitter.seq_count)
        return check(*args)
    s.fitter._maybe_restart = counted
    obs = observations_from_scene(scene)
    for i in range(12):
        o = obs[i]
        t = 100.0 + i * P
        s.on_observation([o.real, o.mirror], t, t + 0.005, t + 0.005 + late * P, tag=i)
        s.fitter.cold_ms = 60.0  # (what a crowd's check took, not measured in the test)
    assert len(ran) == checks, ran


def test_smooth_lag_holds_a_frame_and_ticks_it_out_when_none_follows(body_model, scene):
    s = ready_session(body_model, scene, skip_stale=False, smooth_lag=1)
    clock = [0.0]
    s.lag.clock = lambda: clock[0]
    out = stream(s, scene, 6)
    fitted = [[e.tag for e in ev if e.kind == 'fitted'] for ev in out]
    assert fitted == [[], [0], [1], [2], [3], [4]]  # each frame's answer: the one before
    # refitted between both neighbours, but where the next frame changed beta (this
    # policy refines it every shape_every = 5 frames: frame 5's fit, so frame 4 goes out
    # as fitted)
    smoothed = {e.tag: bool(e.result.extras.get('smoothed')) for ev in out for e in ev
                if e.kind == 'fitted'}
    assert smoothed == {0: True, 1: True, 2: True, 3: True, 4: False}
    assert s.tick(200.0) == []               # frame 5 held: not flush_s old yet
    clock[0] += 0.2
    late = [e for e in s.tick(200.0) if e.kind == 'fitted']
    assert [e.tag for e in late] == [5] and not late[0].result.extras.get('smoothed')
    assert s.close() == []                   # nothing left
    with pytest.raises(ValueError, match='smooth_lag'):
        SessionParams(smooth_lag=2)

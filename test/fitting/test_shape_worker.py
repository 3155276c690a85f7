"""The live stream's shape pass in a worker process, and when its beta is adopted."""

import numpy as np
import pytest
import torch

from mirror_pose_ros.fitting.fitter import MirrorFitter, observations_from_scene
from mirror_pose_ros.fitting.shape_worker import LiveShape, ShapeWorker
from mirror_pose_ros.geometry.camera import project
from mirror_pose_ros.synth.scene import make_scene
from mirror_pose_ros.types import Camera


@pytest.fixture(scope='module')
def scene(body_model):
    return make_scene(body_model, np.random.default_rng(5), frames=12, motion='arm_raises')


def test_worker_shape_pass_equals_the_in_process_one(body_model, scene):
    """The worker runs MirrorFitter.estimate_shape on what it is sent (the fitter's camera,
    normal prior and config, the observations): the same beta as the pass run here, to
    round-off (same code, one thread each)."""
    obs = observations_from_scene(scene)[:8]
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal)
    expected = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                            normal_prior=scene.plane_normal).estimate_shape(obs)
    worker = ShapeWorker()
    try:
        worker.submit(fitter, obs)
        with pytest.raises(RuntimeError, match='already running'):
            worker.submit(fitter, obs)
        betas = worker.result(timeout=120.0)
        assert betas is not None and betas.shape == (1, body_model.num_betas)
        assert np.abs(betas - expected.double().numpy()).max() < 1e-6
        # a bad request is an error answer, and the worker serves the next one
        worker.submit(fitter, obs[:1] * 0)
        with pytest.raises(RuntimeError, match='shape pass failed'):
            worker.result(timeout=60.0)
        # a cancelled pass's answer is dropped: the next result is the next pass's
        fewer = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                             normal_prior=scene.plane_normal).estimate_shape(obs[3:8])
        worker.submit(fitter, obs)
        worker.cancel()
        worker.submit(fitter, obs[3:8])
        betas = worker.result(timeout=120.0)
        assert np.abs(betas - fewer.double().numpy()).max() < 1e-6
        assert float((fewer - expected).abs().max()) > 1e-4  # (not the first's answer)
    finally:
        worker.close(grace_s=60.0)  # (its exit takes a while under a loaded machine)
    assert worker.proc.returncode == 0


def test_adopt_shape_locks_beta_and_rescales_the_warm_start(body_model, scene):
    """adopt_shape: the previous frame is rescaled about the camera centre by the stature
    ratio (its root projects where it did), the next fits keep that beta and stay on the
    data (another stature and proportions: +0.8 on beta 0), the windows stop, shape_status
    says 'locked'; reset frees beta."""
    obs = observations_from_scene(scene)
    f = MirrorFitter(body_model, Camera(scene.K), 'reflect', normal_prior=scene.plane_normal)
    first = [f.fit_frame(o, f.previous_state) for o in obs[:5]]
    before = f.previous_state
    betas = f.seq_betas.double().clone()
    betas[0, 0] += 0.8  # another stature
    f.adopt_shape(betas)
    after = f.previous_state
    names = ('betas', 'body_pose', 'global_orient', 'transl')
    K = torch.as_tensor(scene.K, dtype=torch.float32)
    root_before = body_model(**{k: before[k] for k in names}).joints[:, :1]
    root_after = body_model(**{k: after[k] for k in names}).joints[:, :1]
    assert float((project(root_after, K) - project(root_before, K)).abs().max()) < 1e-3
    ratio = float(f.stature(betas)[0] / f.stature(before['betas'].double())[0])
    assert abs(ratio - 1.0) > 0.01
    depth = float(root_after[0, 0, 2] / root_before[0, 0, 2])
    assert depth == pytest.approx(ratio, rel=1e-4)
    assert f.shape_status() == ('locked', pytest.approx(float(f.stature(betas)[0])))
    results = [f.fit_frame(o, f.previous_state) for o in obs[5:]]
    assert all(np.allclose(r.real.betas, betas[0].numpy(), atol=1e-6) for r in results)
    assert not any(r.extras['shape_window'] for r in results)
    # on the data as before (this clip's noise: 2-7 px median residuals either way)
    worst_before = max(r.reproj_px_real for r in first)
    assert max(r.reproj_px_real for r in results) < 1.25 * worst_before
    with pytest.raises(ValueError, match='non-finite'):
        f.adopt_shape(betas * float('nan'))
    f.reset()
    assert f.shape_status() == ('none', None) and f.fixed_betas is None


class FakeWorker:
    """ShapeWorker's interface: answers with ``betas`` once ``ready`` (or raises)."""

    def __init__(self, betas):
        self.betas, self.ready, self.error = betas, False, None
        self.sent, self.waits, self.cancelled = [], [], 0

    def begin(self, fitter):
        self.sent.append([])

    def add(self, fitter, obs):
        self.sent[-1].append(obs.stamp)

    def end(self):
        pass

    def result(self, timeout=0.0):
        self.waits.append(timeout)
        if self.error:
            raise RuntimeError(self.error)
        return self.betas if self.ready else None

    def cancel(self):
        self.cancelled += 1


def _stream(body_model, scene):
    f = MirrorFitter(body_model, Camera(scene.K), 'reflect', normal_prior=scene.plane_normal)
    betas = np.zeros((1, body_model.num_betas))
    betas[0, 0] = 0.5
    return f, betas, observations_from_scene(scene)  # stamps t / 30 s


def test_live_shape_adopts_the_beta_at_the_due_stamp(body_model, scene):
    """Frames 3, delay 0.1 s: the first 3 observations are sent at the third (stamp
    2/30 s); the beta is asked for at the first observation stamped 2/30 + 0.1 s or later
    (frame 5, exactly 0.1 s after: stamp round-off does not push it to frame 6), waited
    for there (wait: a replay locks at the same frame), and adopted."""
    f, betas, obs = _stream(body_model, scene)
    worker = FakeWorker(betas)
    live = LiveShape(worker, frames=3, delay_s=0.1, wait=True, timeout_s=7.0)
    events = []
    for t, o in enumerate(obs[:8]):
        worker.ready = t >= 5
        events.append(live.observe(f, o))
        f.fit_frame(o, f.previous_state)
    assert worker.sent == [[0.0, 1 / 30, 2 / 30]]
    assert events[2] == ('submitted', 3) and events[5][0] == 'adopted'
    assert all(e is None for i, e in enumerate(events) if i not in (2, 5))
    assert worker.waits == [7.0]  # asked once, at frame 5, waiting up to timeout_s
    assert events[5][1] == pytest.approx(float(f.stature(torch.as_tensor(betas))[0]))
    assert f.shape_status()[0] == 'locked' and np.allclose(f.fixed_betas.numpy(), betas)


def test_live_shape_late_failed_and_reset(body_model, scene):
    """Live (no wait): a worker not done at the due frame is asked again at each later
    observation and its beta adopted when it comes ('late'); a failed pass leaves the
    stream's beta alone and asks no more; reset starts collecting again (cancelling a
    pass still running)."""
    f, betas, obs = _stream(body_model, scene)
    worker = FakeWorker(betas)
    live = LiveShape(worker, frames=2, delay_s=0.0, wait=False)
    assert live.observe(f, obs[0]) is None
    assert live.observe(f, obs[1]) == ('submitted', 2)
    assert live.observe(f, obs[2]) is None and worker.waits == [0.0]  # due, not done
    worker.ready = True
    kind, stature = live.observe(f, obs[3])
    assert kind == 'late' and f.shape_status() == ('locked', pytest.approx(stature))
    assert live.observe(f, obs[4]) is None and len(worker.waits) == 2  # done with it

    f.reset()
    live.reset()
    worker.ready, worker.error = False, 'worker exited'
    live.observe(f, obs[5])
    live.observe(f, obs[6])
    live.reset()  # a pass running: cancelled
    assert worker.cancelled == 1 and live.state == 'collecting'
    live.observe(f, obs[7])
    assert live.observe(f, obs[8]) == ('submitted', 2)
    assert live.observe(f, obs[9]) == ('failed', 'worker exited')
    assert live.observe(f, obs[10]) is None and f.shape_status()[0] == 'none'
    assert worker.sent[-1] == [obs[7].stamp, obs[8].stamp]
    with pytest.raises(ValueError, match='at least 2'):
        LiveShape(worker, frames=1)


def test_live_shape_with_a_dead_worker_fails_cleanly_and_the_windows_lock(body_model, scene):
    """A worker that cannot take the pass (its process gone: the pipe is broken) is a
    'failed' event, not an exception in the node's callback; the node's fallback,
    lock_windows_shape, fixes the last finished window's beta (none yet: nothing locked)."""
    class Dead(FakeWorker):
        def add(self, fitter, obs):
            raise BrokenPipeError(32, 'Broken pipe')
    f, betas, obs = _stream(body_model, scene)
    live = LiveShape(Dead(betas), frames=2)
    assert f.lock_windows_shape() is False  # no window finished yet
    kind, reason = live.observe(f, obs[0])  # its first frame cannot be sent
    assert kind == 'failed' and 'unavailable' in reason and 'Broken pipe' in reason
    for o in obs[:8]:  # windows: the first after 3 frames (2 solver steps a frame)
        f.fit_frame(o, f.previous_state)
        assert live.observe(f, o) is None
    assert f._last_window_betas is not None and f.lock_windows_shape() is True
    assert f.shape_status()[0] == 'locked'
    assert torch.equal(f.fixed_betas, f._last_window_betas.float())


def test_worker_killed_mid_pass_is_an_error_not_a_hang(body_model, scene):
    """The worker process killed while a pass runs: result() raises (EOF on its pipe)
    within the timeout, and the next pass cannot be sent (OSError: broken pipe), which
    LiveShape turns into a 'failed' event at its first frame."""
    import os
    import signal
    obs = observations_from_scene(scene)[:8]
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal)
    worker = ShapeWorker()
    try:
        worker.submit(fitter, obs)
        os.kill(worker.proc.pid, signal.SIGKILL)
        worker.proc.wait(timeout=10)
        with pytest.raises(RuntimeError, match='shape worker'):
            worker.result(timeout=10.0)
        live = LiveShape(worker, frames=2)
        kind, reason = live.observe(fitter, obs[0])
        assert kind == 'failed' and 'unavailable' in reason
    finally:
        worker.close()
    assert worker.proc.returncode == -signal.SIGKILL


def test_streamed_pass_follows_the_streams_calibration(body_model, scene):
    """Frames sent one at a time (begin / add / end) are fitted as they come, and a new
    camera or normal prior on the stream's fitter between two frames reaches the worker
    before the next one: the answer equals the same pass run here with the same change
    at the same frame (and differs from the pass without it). The change comes at frame 1,
    before the first shape window starts (frame 2, config first: 3): a window keeps the
    calibration it started with."""
    obs = observations_from_scene(scene)[:8]
    K2 = scene.K.copy()
    K2[0, 0] *= 1.03
    K2[1, 1] *= 1.03
    tilted = scene.plane_normal + np.array([0.02, 0.0, 0.0])
    tilted /= np.linalg.norm(tilted)

    def local(change):
        f = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                         normal_prior=scene.plane_normal)
        f.reset()
        for t, o in enumerate(obs):
            if change and t == 1:
                f.set_camera(Camera(K2))
                f.normal_prior = tilted
            f.shape_pass_add(o)
        return f.shape_pass_end().double().numpy()
    stream = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal)
    worker = ShapeWorker()
    try:
        worker.begin(stream)
        for t, o in enumerate(obs):
            if t == 1:
                stream.set_camera(Camera(K2))
                stream.normal_prior = tilted
            worker.add(stream, o)
        worker.end()
        betas = worker.result(timeout=120.0)
    finally:
        worker.close()
    expected, unchanged = local(True), local(False)
    assert np.abs(betas - expected).max() < 1e-6
    assert np.abs(unchanged - expected).max() > 1e-4


def test_worker_announces_itself_once_loaded(body_model, scene):
    """ready(): False while the worker loads torch and the model (~1 s), then True; its
    announcement does not stand in for a pass's answer. A killed worker is not ready."""
    obs = observations_from_scene(scene)[:4]
    fitter = MirrorFitter(body_model, Camera(scene.K), 'reflect',
                          normal_prior=scene.plane_normal)
    worker = ShapeWorker()
    try:
        assert not worker.ready()         # (no wait: it is still importing torch)
        assert worker.ready(timeout=120.0)
        worker.submit(fitter, obs)
        assert worker.result(timeout=120.0).shape == (1, body_model.num_betas)
    finally:
        worker.close()
    dead = ShapeWorker()
    dead.proc.kill()
    dead.proc.wait()
    assert not dead.ready(timeout=5.0)
    dead.close()

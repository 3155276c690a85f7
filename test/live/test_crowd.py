"""Several people in a live session and in the scene fitter: every pair fitted under its
own track, the mirror normal shared, tracks that leave and come back, one-pair streams
unchanged."""

import numpy as np
import pytest

from mirror_pose_ros.detect.pairing import RoleTracker
from mirror_pose_ros.eval import metrics
from mirror_pose_ros.eval.crowd import run_crowd, score_crowd
from mirror_pose_ros.fitting.fitter import MirrorFitter
from mirror_pose_ros.fitting.scene import SceneFitter
from mirror_pose_ros.io.observations import Entry
from mirror_pose_ros.live.session import LiveSession, SessionParams
from mirror_pose_ros.synth.crowd import make_crowd, score_pairing
from mirror_pose_ros.types import Camera, Observation


@pytest.fixture(scope='module')
def crowd(body_model):
    return make_crowd(body_model, np.random.default_rng(1), people=3, frames=40)


def _entries(tracker, dets):
    pairs = tracker.update(dets)
    return [Entry(p.real_track, 'pair', dets[p.real], p.mirror_kp) for p in pairs] + \
        [Entry(tracker.last_ids[i], 'unpaired', dets[i], None) for i in tracker.unpaired]


def test_a_session_fits_every_pair_under_its_track(body_model, crowd):
    session = LiveSession(body_model, SessionParams(shape='windows', skip_stale=False))
    session.on_camera(Camera(crowd.scene.K), crowd.scene.image_size, 0.0, 0.0)
    tracker = RoleTracker()
    per_frame = []
    for t, dets in enumerate(crowd.frames):
        entries = _entries(tracker, dets)
        if not any(e.kind == 'pair' for e in entries):
            continue
        events = session.on_observation(entries, t / 30, t / 30, t / 30, tag=t)
        fits = [e for e in events if e.kind in ('fitted', 'fitted_body')]
        per_frame.append(sorted(e.values['track'] for e in fits))
        assert sum(e.kind == 'fitted' for e in events) <= 1  # the primary track's only
    # three tracks, each fitted in (almost) every frame from the fifth on
    tracks = {t for frame in per_frame for t in frame}
    assert len(tracks) == 3
    assert sum(len(f) == 3 for f in per_frame[4:]) >= 0.9 * len(per_frame[4:])
    # one mirror: every track's fit pulled to the scene's normal, near the true one
    assert session.scene is not None and session.scene.normal is not None
    assert metrics.normal_angle_deg(session.scene.normal, crowd.scene.plane_normal) < 1.0


def test_the_scene_normal_is_the_calibrations(body_model, crowd):
    """With the calibration's normal (all pairs' vanishing point) the scene's normal is
    that one, every track's stream plane pulled to it, a new calibration applied to the
    scene; without it, the tracks' fitted normals are averaged (they differ from it)."""
    s = crowd.scene
    off = s.plane_normal + np.array([0.0, 0.01, 0.0])  # a prior 0.6 deg off the truth
    off /= np.linalg.norm(off)

    def obs(t):
        return Observation(real=s.kp2d[t], mirror=s.mirror_kp2d[t], image_size=s.image_size,
                           stamp=t / 30, frame=f'{t:06d}')
    scenes = {}
    for prior in (off, None):
        scene = SceneFitter(lambda: MirrorFitter(body_model, Camera(s.K), 'reflect',
                                                 normal_prior=off), normal_prior=prior)
        for t in range(6):
            scene.fit({2: obs(t)}, t / 30)
        scenes[prior is None] = scene
    with_prior = scenes[False]
    assert np.allclose(with_prior.normal, off, atol=1e-12)
    plane = with_prior.tracks[2].fitter.seq_plane[:3].double().numpy()
    assert np.allclose(plane / np.linalg.norm(plane), off, atol=1e-6)
    fused = scenes[True].normal
    assert metrics.normal_angle_deg(fused, off) > 1e-3  # its own fits, not the prior
    # the live session: a plane update reaches the scene's normal
    session = LiveSession(body_model, SessionParams(shape='windows', skip_stale=False))
    session.on_camera(Camera(s.K), s.image_size, 0.0, 0.0)
    tracker = RoleTracker()
    for t, dets in enumerate(crowd.frames[:8]):
        session.on_observation(_entries(tracker, dets), t / 30, t / 30, t / 30, tag=t)
    assert session.scene is not None
    session.on_plane(off, 8 / 30, 8 / 30)
    for t in range(8, 20):  # (applied from 0.2 s after its stamp: calibration_delay_s)
        session.on_observation(_entries(tracker, crowd.frames[t]), t / 30, t / 30, t / 30)
    assert np.allclose(session.scene.normal, off, atol=1e-9)


def test_more_people_give_a_better_mirror(body_model):
    """The scene's normal (the vanishing point of every pair's correspondences, paired
    ID-less by RoleTracker, the crowd bench's prior) on the bench's seeds 0-3: with 3
    people its error is below that with their first person alone on every seed, and the
    mean below three quarters of it (0.027 and 0.047 deg when written)."""
    from mirror_pose_ros.eval.crowd import alone, scene_normal_prior
    errs = {'one': [], 'three': []}
    for seed in range(4):
        crowd = make_crowd(body_model, np.random.default_rng(seed), people=3, frames=60)
        for name, c in (('three', crowd), ('one', alone(crowd, 0))):
            tracker = RoleTracker()
            prior = scene_normal_prior(c, [tracker.update(f) for f in c.frames])
            errs[name].append(metrics.normal_angle_deg(prior, c.scene.plane_normal))
    assert all(a < b for a, b in zip(errs['three'], errs['one'])), errs
    assert np.mean(errs['three']) < 0.75 * np.mean(errs['one']), errs


def test_a_one_pair_stream_is_unchanged(body_model, crowd):
    """Two arrays (the 50-point observation): 'fitted' events without track values, no
    scene, as before several people."""
    session = LiveSession(body_model, SessionParams(shape='windows', skip_stale=False))
    session.on_camera(Camera(crowd.scene.K), crowd.scene.image_size, 0.0, 0.0)
    s = crowd.scene
    for t in range(5):
        events = session.on_observation([s.kp2d[t], s.mirror_kp2d[t]], t / 30, t / 30, t / 30)
        fitted = [e for e in events if e.kind == 'fitted']
        assert len(fitted) == 1 and 'track' not in fitted[0].values
    assert session.scene is None


def test_a_track_that_leaves_and_comes_back_keeps_its_beta(body_model, crowd):
    s = crowd.scene
    made = []

    def make():
        made.append(MirrorFitter(body_model, Camera(s.K), 'reflect',
                                 normal_prior=s.plane_normal))
        return made[-1]
    scene = SceneFitter(make, reset_gap_s=0.5, forget_s=3.0)

    def obs(t):
        return Observation(real=s.kp2d[t], mirror=s.mirror_kp2d[t], image_size=s.image_size,
                           stamp=t / 30, frame=f'{t:06d}')
    for t in range(10):
        scene.fit({4: obs(t)}, t / 30)
    fitter = scene.tracks[4].fitter
    betas = fitter.seq_betas.clone()
    assert fitter.previous_state is not None
    res = scene.fit({4: obs(10)}, 10 / 30 + 1.0)  # back after 1 s (> reset_gap_s)
    assert len(made) == 1 and scene.tracks[4].fitter is fitter  # the same track, same fitter
    assert fitter.restart_checks == (1, 3, 10)  # (a scene's tracks: scene_restart_checks)
    assert MirrorFitter(body_model, Camera(s.K), 'reflect').restart_checks == (3, 10)
    assert res[4].iterations > 0 and fitter.seq_betas is not None
    assert float((fitter.seq_betas - betas).abs().max()) < 0.5  # its beta, not a new one
    scene.fit({5: obs(11)}, 10 / 30 + 5.0)  # 4 unseen for 4 s (> forget_s): forgotten
    assert scene.tracked() == [5] and len(made) == 2


def test_the_crowd_pipeline_pairs_and_fits_every_person(body_model, crowd):
    """ID-less shuffled detections -> pairs -> one fitter per track: at least 97% of the
    person-frames paired right, no identity switch, every person fitted within 80 mm."""
    pairings, fits, ms, prior = run_crowd(body_model, crowd)
    answers = [[(q.real, q.mirror, q.real_track) for q in a] for a in pairings]
    pairing = score_pairing(crowd, answers)
    assert pairing['accuracy'] >= 0.97 and pairing['id_switches'] == 0
    score = score_crowd(crowd, pairings, fits)
    assert score['tracks'] == 3 and score['fitted'] >= 0.9 * pairing['pairable']
    assert score['mpjpe_mm'] < 80.0 and score['pa_mpjpe_mm'] < 40.0
    assert score['normal_err_deg'] < 1.0


def test_the_tracks_share_the_mirror_offset(body_model, crowd):
    """Seed 1's 3 people (the live crowd test's clip, with occlusion): each track alone
    settles on its own stature and so its own scale, and their mirror offsets spread
    over 10% (the second person's fit 12% too big, standing behind another person
    through the nodes). Sharing the offset (SceneFitter's default) brings them within
    3% of each other, and the people's layout (mid hips after one scale for the scene)
    within 0.7x of its error; the poses stay (PA-MPJPE within 10%)."""
    scores, spreads = {}, {}
    for share in (False, True):
        pairings, fits, _, _ = run_crowd(body_model, crowd, share_scale=share)
        last = {tid: r for frame in fits for tid, r in frame.items()}  # each one's last
        offsets = [abs(r.extras['stream_plane'][1]) for r in last.values()]
        assert len(offsets) == 3
        spreads[share] = max(offsets) / min(offsets) - 1.0
        scores[share] = score_crowd(crowd, pairings, fits)
    assert spreads[False] > 0.10 and spreads[True] < 0.03, spreads
    assert scores[True]['layout_mm'] < 0.7 * scores[False]['layout_mm'], scores
    assert scores[True]['pa_mpjpe_mm'] < 1.1 * scores[False]['pa_mpjpe_mm'], scores


def _stream_fits(body_model, crowd, lag):
    """{(tag, track): FitResult} of a session over the crowd, and per call the tags of
    the fits it returned; the person each (tag, track) follows."""
    session = LiveSession(body_model, SessionParams(shape='windows', skip_stale=False,
                                                    smooth_lag=lag))
    session.on_camera(Camera(crowd.scene.K), crowd.scene.image_size, 0.0, 0.0)
    tracker, fits, tags, who = RoleTracker(), {}, {}, {}
    for t, dets in enumerate(crowd.frames):
        pairs = tracker.update(dets)
        for p in pairs:
            who[(t, p.real_track)] = crowd.truth[t][p.real][0]
        entries = [Entry(p.real_track, 'pair', dets[p.real], p.mirror_kp) for p in pairs]
        if not entries:
            continue
        events = session.on_observation(entries, t / 30, t / 30, t / 30, tag=t)
        tags[t] = [e.tag for e in events if e.kind in ('fitted', 'fitted_body')]
        fits.update({(e.tag, e.result.extras['track']): e.result for e in events
                     if e.kind in ('fitted', 'fitted_body')})
    held = [e for e in session.close() if e.kind in ('fitted', 'fitted_body')]
    fits.update({(e.tag, e.result.extras['track']): e.result for e in held})
    return fits, tags, who, session


def test_smooth_lag_sends_every_fit_a_frame_late_and_closer(body_model, crowd):
    live, _, who, _ = _stream_fits(body_model, crowd, 0)
    lagged, tags, _, session = _stream_fits(body_model, crowd, 1)
    assert set(lagged) == set(live)  # nothing lost (the last frame's on close)
    # each call answers with the frame before's fits (none with its own)
    assert all(all(tag < t for tag in got) for t, got in tags.items())
    assert sum(t - 1 in got for t, got in tags.items()) >= 0.9 * len(tags)
    assert session.lag.refits >= 0.8 * len(lagged)

    def pa(fits):
        return np.mean([metrics.pa_mpjpe(r.keypoints[None], crowd.kp3d[who[k], k[0]][None])
                        for k, r in fits.items()])
    assert pa(lagged) < 0.93 * pa(live), (pa(live), pa(lagged))
    # the stream's own fits are unchanged (the refits never reach its fitters): each
    # track's last frame, sent as fitted on close, is the lag-free session's to the digit
    last = {}
    for tag, track in lagged:
        last[track] = max(last.get(track, tag), tag)
    for track, tag in last.items():
        assert not lagged[(tag, track)].extras.get('smoothed')
        assert np.allclose(lagged[(tag, track)].keypoints, live[(tag, track)].keypoints,
                           atol=1e-9)

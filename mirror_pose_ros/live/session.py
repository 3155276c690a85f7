"""A live stream's fitting, ROS-free: the pose_fitting node converts messages, calls
:class:`LiveSession`, and publishes the :class:`Event` s it returns.

The session owns what happens between messages: the fitter (made when the first camera
arrives, remade when the intrinsics change much), calibration updates applied at stamped
frame boundaries (:class:`~.timing.CalibrationSchedule`), ordering, gaps and stale frames
(:class:`~.timing.StreamTiming`), observations that arrive before any camera (held, then
fitted), and the stream's shape policy (:data:`SHAPE_POLICIES`).

Times are seconds: ``stamp`` (the image's), ``received`` and ``now`` (the node's clock).
``tag`` is any value the caller attaches to an observation or a calibration (the message
header's stamp, say); it comes back on the events that answer it.
"""

import collections
import time
from dataclasses import dataclass, field
from typing import Any, List, Optional

import numpy as np

from mirror_pose_ros.fitting import fast
from mirror_pose_ros.fitting.fitter import MirrorFitter
from mirror_pose_ros.fitting.stages import load_config
from mirror_pose_ros.io.observations import Entry
from mirror_pose_ros.live.timing import CalibrationSchedule, StreamTiming
from mirror_pose_ros.types import Camera, FitResult, Observation
from mirror_pose_ros.validation import check_keypoints

# The stream's beta (the images fix the body's proportions weakly and its scale not at all;
# every change of beta rescales the scene, so a stream settles on one).
SHAPE_POLICIES = {
    'worker': 'the offline shape pass over the stream\'s first shape_frames observations, '
              'run in a worker process; locked from the first observation stamped '
              'shape_delay_s after the last of them, or once the pass is done (default; '
              'the same stature whichever frames the stream had time to fit)',
    'windows': 'the last shape window\'s beta, locked after shape_frames fitted frames',
    'running': 'shape windows all stream long: beta keeps changing (each change rescales '
               'the scene)',
    'per_frame': 'no windows: beta refined per frame towards its running mean, which '
                 'stays near the prior mean',
}


@dataclass
class SessionParams:
    """The session's settings (the pose_fitting parameters of the same names)."""
    method: str = 'reflect'
    height: float = 0.0               # the subject's stature (m); 0: unknown
    reset_gap_s: float = 1.0
    calibration_delay_s: float = 0.2
    skip_stale: bool = True
    stale_frames: float = 1.5
    catch_up_s: float = 1.0           # stale frames are fitted this long from the start
    catch_up_max_s: float = 3.0       # and after it until a frame is on time, this long
    catch_up_deadline: bool = True    # ... but a late frame whose backlog would outlast
    #                                   catch_up_s at the frames' cost is skipped
    max_ahead_s: float = 5.0
    rewind_after: int = 5
    shape: str = 'worker'             # one of SHAPE_POLICIES
    shape_frames: int = 15
    shape_delay_s: float = 0.3
    max_waiting: int = 30             # observations held before the first camera
    big_focal_change: float = 0.05    # a larger relative change restarts the stream
    smooth_lag: int = 0               # 1: every fit sent a frame late, refitted between
    #                                   both neighbours (live/lag.py)

    def __post_init__(self):
        if self.shape not in SHAPE_POLICIES:
            raise ValueError(f'shape policy {self.shape!r}: one of {sorted(SHAPE_POLICIES)}')
        if self.shape in ('worker', 'windows') and self.shape_frames < 2:
            raise ValueError(f'shape_frames: at least 2 for the {self.shape!r} policy')
        if self.smooth_lag not in (0, 1):
            raise ValueError(f'smooth_lag: 0 or 1 frames, got {self.smooth_lag}')


@dataclass
class Event:
    """One answer of the session.

    kind: ``fitted`` (``result`` set; the primary track's), ``fitted_body`` (another
    tracked person's fit, ``values['track']``), ``queued`` (held until a camera arrives), ``warn``
    (an input refused, a frame skipped or not fitted, a shape pass that failed) or ``info``
    (log only). ``counted``: a warn that drops a frame. ``throttle``: log it at most once a
    second (stale frames).
    """

    kind: str
    message: str
    tag: Any = None
    values: dict = field(default_factory=dict)
    result: Optional[FitResult] = None
    counted: bool = True
    throttle: bool = False


class LiveSession:
    """One observation stream's fitting state (see the module docstring).

    Args:
        model: the body model.
        params: :class:`SessionParams`.
        worker: the ``worker`` policy's started shape worker
            (:class:`~mirror_pose_ros.fitting.shape_worker.ShapeWorker`, or any object with
            its interface; the caller starts it before loading its own model, so they load
            side by side), or None: the stream then locks beta from the windows (the
            ``windows`` policy), and ``worker_error`` says why in an info event.
    """

    def __init__(self, model, params=None, worker=None, worker_error=None):
        self.model, self.p = model, params or SessionParams()
        p = self.p
        self.timing = StreamTiming(p.reset_gap_s, p.stale_frames, p.skip_stale,
                                   p.max_ahead_s, p.rewind_after)
        self.schedule = CalibrationSchedule(p.calibration_delay_s)
        self.fitter = self.camera = self.size = self.normal = None
        self._checks_left = 0  # early-track checks this frame may still run (_restart_gate)
        self._frame_clock = None  # (stamp, now, clock()) of the frame being fitted
        self.clock = time.perf_counter  # (the seconds a frame's fit has taken so far)
        self.frames = self.dropped = 0
        self.waiting = []         # (people, stamp, received, tag, frame) before a camera
        self.flush_at = None      # when the held ones are fitted without a plane
        self.worker, self.shape = worker, None
        self.primary = self.primary_seen = None  # the track the stream's fitter follows
        self.stream_start = None  # stamp of the stream's first observation (or last reset)
        self.caught_up = False    # a frame on time since catch_up_s (the start's backlog gone)
        self.frame_costs = collections.deque(maxlen=5)  # s, the last frames fitted one a call
        self._deadline_skips = 0  # frames skipped in a row by the first second's deadline
        self.scene = None         # the other tracks' fitters (several people)
        self.startup = []         # events of the constructor (for the caller's log)
        self.lag = None           # smooth_lag: the fits held a frame (live/lag.py)
        if p.smooth_lag:
            from mirror_pose_ros.fitting.smoother import smooth_options
            from mirror_pose_ros.live.lag import LagSmoother
            opts = smooth_options(load_config())
            self.lag = LagSmoother(**{k: opts[k] for k in ('iters', 'weight', 'hidden_gain')
                                      if k in opts})
        self._fitted_by = ({}, {})  # the last frame's {track: fitter}, {track: Observation}
        # First calls (imports, caches, BLAS buffers) paid now, before any stream: one fit of
        # a synthetic frame through a default camera (MirrorFitter.warm_up); a stream's own
        # fitter then starts warm.
        from mirror_pose_ros.geometry.intrinsics import intrinsics_from_focal
        probe = MirrorFitter(model, Camera(intrinsics_from_focal(1400.0, (960.0, 540.0))),
                             p.method if p.method in ('reflect', 'single') else 'reflect')
        probe.warm_up()
        self.warmed = probe.warmed_up
        if p.shape == 'worker' and p.method == 'reflect' and worker is not None:
            from mirror_pose_ros.fitting.shape_worker import LiveShape
            self.shape = LiveShape(worker, p.shape_frames, p.shape_delay_s,
                                   wait=not p.skip_stale)
        elif p.shape == 'worker' and p.method == 'reflect':
            self.startup.append(Event('info', f'no shape worker ({worker_error}): beta '
                                      'locks from the shape windows instead'))

    # ------------------------------------------------------------------ calibration
    def on_camera(self, camera: Camera, size, now: float, stamp: float,
                  tag=None) -> List[Event]:
        """New intrinsics (already validated: :func:`~mirror_pose_ros.validation.
        check_camera`), stamped ``stamp``."""
        return self._calibration(stamp, 'camera', (camera, tuple(size)), now)

    def on_plane(self, normal, now: float, stamp: float, tag=None) -> List[Event]:
        """A new mirror normal prior (unit, camera frame), stamped ``stamp``."""
        return self._calibration(stamp, 'plane', np.asarray(normal, dtype=np.float64), now)

    def _calibration(self, stamp, kind, value, now):
        # Before the first fit every update applies at once: the mirror plane that follows
        # the first camera_info must reach the first cold start.
        if self.fitter is None or self.frames == 0:
            return self._apply(kind, value, now)
        self.schedule.add(stamp, kind, value)
        return []

    def _apply(self, kind, value, now):
        if kind == 'plane':
            self.normal = value
            if self.fitter is None:
                return []
            self.fitter.normal_prior = value  # a new prior; the warm start stays
            if self.scene is not None:
                self.scene.normal_prior = value  # (the scene's normal: all pairs' VP)
                for track in self.scene.tracks.values():
                    track.fitter.normal_prior = value
            return self._flush_waiting(now) if self.waiting else []
        camera, size = value
        if self.camera is not None and self.size == size:
            if np.allclose(camera.K, self.camera.K, rtol=1e-6):
                return []
            big = abs(camera.focal - self.camera.focal) > \
                self.p.big_focal_change * self.camera.focal
            self.camera = camera
            if not big:  # a refined focal: keep the stream
                self.fitter.set_camera(camera)
                for track in (self.scene.tracks.values() if self.scene else ()):
                    track.fitter.set_camera(camera)
                return []
        self.camera, self.size = camera, size
        return self._new_fitter(now)

    def _new_fitter(self, now):
        self.scene = None  # (the other tracks' fitters: remade with the new camera)
        config = load_config()
        window = config.get('shape_window') or {}
        if self.p.shape == 'per_frame':
            config['shape_window'] = {'frames': 0}
        elif self.p.shape == 'windows' or (self.p.shape == 'worker' and self.shape is None):
            config['shape_window'] = {**window, 'lock_after': self.p.shape_frames}
        self.fitter = MirrorFitter(self.model, self.camera, self.p.method,
                                   normal_prior=self.normal, height=self.p.height or None,
                                   config=config)
        if not self.warmed:
            self.fitter.warm_up()  # first calls off the stream's first frames
        self.fitter.restart_gate = self._restart_gate
        if self.shape is not None:
            self.shape.reset()  # a new stream (new intrinsics): its own first frames
        normal = None if self.normal is None else np.round(self.normal, 3)
        events = [Event('info', f'fitter ready: focal {self.camera.focal:.0f} px, normal '
                                f'{normal}')]
        if self.waiting and self.normal is not None:
            events += self._flush_waiting(now)
        elif self.waiting:
            # Not yet: the calibration's mirror/plane comes right after its camera_info and
            # flushes them; without one they are fitted 0.5 s later (tick) or with the next
            # observation.
            self.flush_at = now + 0.5
        return events

    def tick(self, now: float) -> List[Event]:
        """Call now and then (the node's timer): fits the held observations once due, and
        sends the fits ``smooth_lag`` held where no next frame came."""
        events = []
        if self.flush_at is not None and now >= self.flush_at and self.fitter is not None:
            events = self._flush_waiting(now)
        if self.lag is not None:
            events += self.lag.flush()
        return events

    def _flush_waiting(self, now):
        self.flush_at = None
        waiting, self.waiting = self.waiting, []
        events = []
        for people, stamp, received, tag, frame in waiting:
            events += self._observe(people, stamp, received, now, tag, frame)
        return events

    # ------------------------------------------------------------------ observations
    def on_observation(self, people, stamp: float, received: float, now: float, tag=None,
                       frame: str = '') -> List[Event]:
        """One observation: ``people`` [real (25, 3), reflection (25, 3)] pixels and
        confidence (checked against the image size here), or the tracked entries of several
        people (:class:`~mirror_pose_ros.io.observations.Entry`). The pair of the primary
        track goes through the stream's fitter (``fitted`` events, as with one pair); the
        other pairs are fitted by per-track fitters sharing the mirror normal
        (``fitted_body`` events)."""
        if self.fitter is None:
            if len(self.waiting) < self.p.max_waiting:
                self.waiting.append((people, stamp, received, tag, frame))
                return [Event('queued', 'queued: no camera_info yet', tag,
                              self._counts(queued=len(self.waiting)), counted=False)]
            return [self._warn(tag, 'no camera_info yet: frame dropped')]
        events = self._flush_waiting(now) if self.waiting else []
        began = self.clock()
        mine = self._observe(people, stamp, received, now, tag, frame)
        if any(e.kind in ('fitted', 'fitted_body') for e in mine):
            self.frame_costs.append(self.clock() - began)  # (what a frame costs now)
        return events + mine

    def _observe(self, people, stamp, received, now, tag, frame):
        """One observation's events (with ``smooth_lag``, the fits the frame before's)."""
        self._fitted_by = ({}, {})
        events = self._observe_now(people, stamp, received, now, tag, frame)
        if self.lag is None:
            return events
        return self.lag.process(events, *self._fitted_by)

    def _observe_now(self, people, stamp, received, now, tag, frame):
        try:
            obs, primary, others, unpaired = self._observation(people, stamp, frame)
        except ValueError as exc:
            return [self._warn(tag, f'observation dropped: {exc}')]
        verdict = self.timing.admit(stamp, received, now)
        if not verdict.fit and not verdict.stale:
            return [self._warn(tag, verdict.reason)]
        if verdict.reset or self.stream_start is None:
            self.stream_start = stamp  # (the catch-up grace counts from here)
            self.caught_up = False
        if verdict.reset:
            self.fitter.reset()  # track lost, or a new timeline: cold start
            if self.shape is not None:
                self.shape.reset()  # perhaps someone else: the shape is learnt again
        self.dropped += verdict.missing  # frames the queue dropped while we fitted
        events = []
        for kind, value in self.schedule.due(stamp):
            events += self._apply(kind, value, now)
        if self.shape is not None:
            events += self._shape_event(tag, self.shape.observe(self.fitter, obs))
        since, on_time = stamp - self.stream_start, self.timing.on_time(stamp, now)
        if since >= self.p.catch_up_s and on_time:
            self.caught_up = True
        if verdict.stale and since >= self.p.catch_up_s and (
                self.caught_up or since >= max(self.p.catch_up_max_s, self.p.catch_up_s)):
            return events + [self._warn(tag, verdict.reason, throttle=True)]
        if verdict.stale and since < self.p.catch_up_s and self.p.catch_up_deadline and \
                self._deadline_skips < 3 and self._backlog_outlasts(stamp, now, since):
            # (3 in a row at most: after more, the bodies had moved too far for a warm
            # start: 15 skipped in a row, then 3 cold starts took 530 ms, a backlog anew)
            self._deadline_skips += 1
            return events + [self._warn(tag, verdict.reason + ' (the start\'s backlog '
                                        'would outlast catch_up_s)', throttle=True)]
        self._deadline_skips = 0
        # (within catch_up_s of the stream's start a late frame is fitted, not skipped:
        # the cold start and the frames held for the camera make the first ones late, and
        # the queue is caught up on a warm start's few milliseconds a frame. Where that
        # backlog outlasts catch_up_s, late frames are fitted until one is on time, for
        # catch_up_max_s at most: a 3-person demo's first cold starts once took 400 ms and
        # the frames at 1.0-1.1 s, still behind them, were skipped 4 in a row.)
        self._checks_left = int(on_time)
        self._frame_clock = (stamp, now, self.clock())
        fitter = self.fitter if primary == self.primary else None
        self._note_fitting(primary, fitter, obs, others)
        if fitter is None:  # the primary track is briefly gone: the others only
            return events + self._fit_others({primary: obs, **others}, stamp, tag,
                                             unpaired)[1]
        res, bodies = self._fit_primary(primary, fitter, obs, others, stamp, tag, unpaired)
        if isinstance(res, ValueError):
            fitter.previous_state = None
            return events + [self._warn(tag, f'frame not fitted: {res}')] + bodies
        self.frames += 1
        res.extras['track'] = primary
        shape, stature = self.fitter.shape_status()
        values = self._counts(shape=shape, stature_m=f'{stature:.3f}',
                              residual_px_real=f'{res.reproj_px_real:.2f}',
                              residual_px_mirror=f'{res.reproj_px_mirror or 0:.2f}',
                              iterations=res.iterations, fit_ms=f'{res.time_ms:.1f}')
        if others or unpaired or self.scene is not None:
            values.update(track=primary, bodies=1 + len(others), unpaired=unpaired)
        return events + [Event('fitted', 'fitted', tag, values, result=res)] + bodies

    def _note_fitting(self, primary, fitter, obs, others):
        """What this frame's fits are of, for ``smooth_lag``: each pair's Observation and
        the primary's fitter (the scene's tracks add theirs, :meth:`_fit_others`)."""
        fitters, observations = self._fitted_by
        observations.update(others)
        observations[primary] = obs
        if fitter is not None:
            fitters[primary] = fitter

    def _backlog_outlasts(self, stamp, now, since):
        """Whether, fitting every frame from this late one on, the stream would still be
        over a frame interval behind at catch_up_s: its backlog now (frame intervals)
        less what each frame's slack drains (1 - cost / interval, the cost the median of
        the last 3-5 frames fitted: a cold start among them is outvoted) over the frames
        left until then. Such a late frame is skipped: a backlog that outlasts the first
        second is paid for by the frames after it, late (a 3-person stream's first cold
        starts, 250-460 ms, drained at 5-8 ms a frame, held every frame 450 ms late for 3 s
        and then lost 21), while one stream's (one cold start, 2-3 frames) drains in a few
        frames and is fitted whole."""
        t = self.timing
        late = t.late_frames(stamp, now)
        if late is None or len(self.frame_costs) < 3 or not t.period:
            return False  # (the cost not known yet, past the cold start: fitted)
        cost = float(fast.median(self.frame_costs)) / t.period
        left = max(self.p.catch_up_s - since, 0.0) / t.period
        # (on time at catch_up_s, not just within stale_frames: a frame's cost varies by
        # half in a slow hour, and a backlog left at 1 s is paid for by the frames after)
        return late + left * (cost - 1.0) > 1.0

    def camera_known(self) -> bool:
        """Whether a camera_info has been taken (frames are fitted, not held)."""
        return self.camera is not None

    def _observation(self, people, stamp, frame):
        """(the primary pair's Observation, its track id, the other pairs {track:
        Observation}, unpaired count) of an observation's people or entries."""
        if people and isinstance(people[0], Entry):
            entries = people
        elif len(people) != 2:
            raise ValueError(f'an observation holds 2 people (real, reflection), got '
                             f'{len(people)}')
        else:
            entries = [Entry(0, 'pair', people[0], people[1])]
        pairs = {e.track: Observation(real=check_keypoints(e.real, self.size),
                                      mirror=check_keypoints(e.mirror, self.size),
                                      image_size=self.size, stamp=stamp, frame=frame)
                 for e in entries if e.kind == 'pair'}
        if not pairs:
            raise ValueError('no person/reflection pair in it')
        unpaired = sum(e.kind == 'unpaired' for e in entries)
        primary = self._primary_track(pairs, stamp)
        others = {t: o for t, o in pairs.items() if t != primary}
        return pairs[primary], primary, others, unpaired

    def _primary_track(self, pairs, stamp):
        """The track the stream's fitter follows: the same one while it is seen; once it
        has been gone for reset_gap_s, the lowest track id here (the stream restarts)."""
        if self.primary in pairs:
            self.primary_seen = stamp
            return self.primary
        if self.primary is None or not 0 <= stamp - self.primary_seen <= self.p.reset_gap_s:
            # (gone for reset_gap_s, or a stamp before its last one: a new timeline)
            if self.primary is not None and self.fitter is not None:
                self.fitter.reset()  # someone else now: their own stream
                if self.shape is not None:
                    self.shape.reset()
            self.primary, self.primary_seen = min(pairs), stamp
            return self.primary
        return min(pairs)  # (the primary is briefly gone: this frame's lowest id)

    def _fit_primary(self, primary, fitter, obs, others, stamp, tag, unpaired):
        """The primary track's fit (its FitResult, or the ValueError it raised) and the
        other bodies' events: with others in the frame (or a scene begun), all of them
        together (:meth:`_fit_others`)."""
        if others or self.scene is not None:
            return self._fit_others(others, stamp, tag, unpaired, own=(primary, fitter, obs))
        try:
            return fitter.fit_frame(obs, fitter.previous_state), []
        except ValueError as exc:
            return exc, []

    def _fit_others(self, others, stamp, tag, unpaired, own=None):
        """The other pairs of the frame (one fitter each, the mirror normal shared with
        the primary's), and with ``own`` (track, fitter, Observation) the primary too,
        all warm solves together (:meth:`SceneFitter.fit`). Returns (the primary's
        FitResult, the ValueError of its fit, or None; the others' ``fitted_body``
        events)."""
        if self.scene is None:
            if not others:
                return None, []
            from mirror_pose_ros.fitting.scene import SceneFitter
            # (a stature given for the stream holds every track's scale: none to share)
            self.scene = SceneFitter(self._body_fitter, self.p.reset_gap_s,
                                     normal_prior=self.normal, share_scale=not self.p.height)
        mine = {} if own is None else {own[0]: own[1:]}
        results = self.scene.fit(others, stamp, own=mine)
        for tid in results:
            if tid in self.scene.tracks:
                self._fitted_by[0].setdefault(tid, self.scene.tracks[tid].fitter)
        res = None if own is None else results.pop(own[0], self.scene.errors.get(own[0]))
        n = len(results) + int(isinstance(res, FitResult))
        return res, [Event('fitted_body', 'fitted', tag, {
            'track': tid, 'residual_px_real': f'{res.reproj_px_real:.2f}',
            'fit_ms': f'{res.time_ms:.1f}', 'bodies': n,
            'unpaired': unpaired}, result=res) for tid, res in sorted(results.items())]

    def _body_fitter(self):
        """A fitter for another tracked person: the stream's camera and normal prior, its
        beta from its shape windows, locked after shape_frames frames."""
        config = load_config()
        window = config.get('shape_window') or {}
        config['shape_window'] = {**window, 'lock_after': self.p.shape_frames}
        fitter = MirrorFitter(self.model, self.camera, self.p.method,
                              normal_prior=self.normal, height=self.p.height or None,
                              config=config)
        fitter.restart_gate = self._restart_gate
        return fitter

    def _restart_gate(self, fitter):
        """Whether a fitter's early-track check (a cold start) may run on this frame: one
        a frame, on a frame that is on time (a late one defers it to one that is: the first
        second of a crowd held 6 checks and 3 cold starts), and only where the stream's
        frame budget holds a cold start: the frames behind it must stay within
        stale_frames of their time, (1 + stale_frames) x the frame interval with a 20%
        margin, counted from how late the frame is by now (its own lag and the bodies
        fitted before this one). At 30 fps that is 67 ms on time; at 60 fps 33 ms, less
        than a cold start here (40-50 ms), which made 2-16 frames stale a run: no checks
        there. (A crowd's check of 60 ms on a frame already half an interval late made
        the next frame stale.)"""
        t = self.timing
        if self._checks_left <= 0:
            return False
        if t.period is not None and t.period > 0 and t.skip_stale:
            late = 0.0
            if self._frame_clock is not None:
                stamp, now, began = self._frame_clock
                late = max(t.late_frames(stamp, now + self.clock() - began) or 0.0, 0.0)
            if late + fitter.cold_ms / (1000.0 * t.period) > 0.8 * (1.0 + t.stale_frames):
                return False
        self._checks_left -= 1
        return True

    def _shape_event(self, tag, event):
        if event is None:
            return []
        kind, value = event
        if kind == 'submitted':
            return [Event('info', f'shape pass: the first {value} observations are with the '
                                  'worker', tag)]
        if kind in ('adopted', 'late'):
            return [Event('info', f'beta locked: stature {value:.3f} m (shape pass)' +
                          (' after its due frame' if kind == 'late' else ''), tag)]
        locked = self.fitter.lock_windows_shape()  # as the 'windows' policy does
        return [self._warn(tag, f'shape pass failed ({value}): beta ' + (
            'locked from the shape windows' if locked else 'stays the shape windows\' '
            'running estimate'), counted=False)]

    def _counts(self, **values):
        return {**values, 'frames': self.frames, 'frames_dropped': self.dropped}

    def refuse(self, tag, text, counted=False):
        """A warn event for an input refused before it reached the session (a message
        that does not convert); ``counted``: it was a frame."""
        return self._warn(tag, text, counted=counted)

    def _warn(self, tag, text, throttle=False, counted=True):
        self.dropped += int(counted)
        return Event('warn', text, tag, self._counts(), counted=counted, throttle=throttle)

    def close(self) -> List[Event]:
        """Stop the shape worker, if any. Returns the fits ``smooth_lag`` still held."""
        held = self.lag.flush(force=True) if self.lag is not None else []
        if self.worker is not None:
            self.worker.close()
            self.worker = None
        return held

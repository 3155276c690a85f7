"""Timing decisions of a live stream, ROS-free: which observation is fitted, which is
refused or skipped, when the stream restarts, and when a calibration update applies.

Times are seconds on one clock: ``stamp`` (the image's time, from the sender), ``received``
(when the middleware got the message) and ``now`` (when the decision is made), the latter
two on the receiving node's clock.
"""

import collections
import math
from dataclasses import dataclass

import numpy as np


@dataclass
class Verdict:
    """What to do with one observation.

    fit: fit it (False: refused or skipped, ``reason`` says why). reset: the stream starts
    anew with it (a gap in stamps, or a new timeline): forget the warm start. missing:
    frames the stream's period says came between the previous observation and this one.
    stale: skipped because newer frames are due (not an error of the input).
    """

    fit: bool
    reason: str = ''
    reset: bool = False
    missing: int = 0
    stale: bool = False


class StreamTiming:
    """Ordering, gaps and stale frames of one observation stream.

    * A stamp that is not finite, or more than ``max_ahead_s`` ahead of ``now``, is
      refused: it would otherwise become the stream's latest and make every later frame
      "not after the previous".
    * A stamp not after the previous is refused; ``rewind_after`` such refusals in a row
      start a new timeline (a sender restarted, a replay looped, one earlier stamp was
      wrong): the stream resets there instead of refusing for ever.
    * A gap longer than ``reset_gap_s`` resets the stream (track lost).
    * The frame period is the median of the last ``period_window`` stamp gaps, forgotten on
      every reset, so one odd gap (a 1 ms duplicate) does not become the stream's period.
    * With ``skip_stale``, an observation is stale when its age exceeds the stream's usual
      reception lag (the smallest of the last 60 frames: transport plus clock offset) by
      more than ``stale_frames`` periods: a newer frame is due, so this one is skipped.
    """

    def __init__(self, reset_gap_s=1.0, stale_frames=1.5, skip_stale=True, max_ahead_s=5.0,
                 rewind_after=5, period_window=30):
        self.reset_gap_s, self.stale_frames, self.skip_stale = reset_gap_s, stale_frames, \
            skip_stale
        self.max_ahead_s, self.rewind_after = max_ahead_s, rewind_after
        self.last = None
        self.gaps = collections.deque(maxlen=period_window)
        self._period = None
        self.lags = collections.deque(maxlen=60)
        self.backwards = 0

    @property
    def period(self):
        """The stream's frame interval (s), or None before two frames."""
        if not self.gaps:
            return None
        if self._period is None:  # (a median of up to period_window gaps, once per gap)
            self._period = float(np.median(self.gaps))
        return self._period

    def restart(self):
        """Forget the stream's timing (its period and lag); the order is kept."""
        self.gaps.clear()
        self._period = None
        self.lags.clear()

    def admit(self, stamp, received, now):
        """Verdict on the observation stamped ``stamp``, received at ``received``."""
        if not math.isfinite(stamp):
            return Verdict(False, f'stamp {stamp} is not finite: frame dropped')
        if stamp - now > self.max_ahead_s:
            return Verdict(False, f'stamp {stamp:.3f} is {stamp - now:.1f} s ahead of the '
                           f'clock (max_ahead_s {self.max_ahead_s:g}): frame dropped')
        reset = False
        if self.last is not None and stamp <= self.last:
            self.backwards += 1
            if self.backwards < self.rewind_after:
                return Verdict(False, f'stamp {stamp:.3f} not after the previous '
                               f'{self.last:.3f}: frame dropped')
            reset = True  # a new timeline: start over from this frame
        self.backwards = 0
        missing = 0
        if self.last is not None and not reset:
            gap = stamp - self.last
            if gap > self.reset_gap_s:
                reset = True
            else:
                period = self.period
                if period is not None and period > 0:
                    missing = max(int(round(gap / period)) - 1, 0)
                self.gaps.append(gap)
                self._period = None
        if reset:
            self.restart()
        self.last = stamp
        self.lags.append(received - stamp)
        if self._stale(stamp, now):
            return Verdict(False, f'stale observation {stamp:.3f} skipped (a newer one is '
                           'due)', reset=reset, missing=missing, stale=True)
        return Verdict(True, reset=reset, missing=missing)

    def late_frames(self, stamp, now):
        """How late the observation stamped ``stamp`` is at ``now``, in frame intervals
        beyond the stream's usual lag; None before the period and a lag are known."""
        period = self.period
        if period is None or period <= 0 or not self.lags:
            return None
        return ((now - stamp) - min(self.lags)) / period

    def on_time(self, stamp, now, frames=0.5):
        """Whether the observation stamped ``stamp`` is within ``frames`` frame intervals
        of the stream's usual lag (no backlog): a frame that may take longer to fit.
        Always True without skip_stale (deterministic replays)."""
        late = self.late_frames(stamp, now)
        return not self.skip_stale or late is None or late <= frames

    def _stale(self, stamp, now):
        late = self.late_frames(stamp, now)
        return bool(self.skip_stale and late is not None and late > self.stale_frames)


class CalibrationSchedule:
    """Calibration updates applied at stamped frame boundaries, not on arrival.

    An update stamped t (the observation that produced it) applies before the first
    observation stamped t + ``delay_s`` or later, so the fitted outputs do not depend on
    delivery timing and a replay of the recorded inputs reproduces them. Updates of one
    kind with the same stamp replace each other (the later arrival wins); values are never
    compared, so they may hold arrays.
    """

    def __init__(self, delay_s=0.2):
        self.delay_s = delay_s
        self.pending = []  # [(stamp, arrival order, kind, value)]
        self._order = 0

    def add(self, stamp, kind, value):
        """An update of ``kind`` stamped ``stamp`` (an earlier one of the same kind and
        stamp is replaced)."""
        self.pending = [u for u in self.pending if not (u[0] == stamp and u[2] == kind)]
        self.pending.append((stamp, self._order, kind, value))
        self._order += 1

    def due(self, stamp):
        """The updates due before the observation stamped ``stamp``: [(kind, value)] in
        stamp order (arrival order for equal stamps); they leave the schedule."""
        due = [u for u in self.pending if u[0] + self.delay_s <= stamp]
        self.pending = [u for u in self.pending if u[0] + self.delay_s > stamp]
        return [(kind, value) for _, _, kind, value in sorted(due, key=lambda u: u[:2])]

    def clear(self):
        """Forget every pending update."""
        self.pending = []


class SourceSchedule:
    """A fixed-rate source's frame times, camera-like: frame i is stamped t0 + i / rate.

    A timer that drives the source ticks on a phase of its own: if the first tick (which
    sets t0) came late, every later tick comes a little before its frame is due, and
    without a lock each frame would wait one whole tick (a constant extra period of
    latency). ``due(now)`` locks onto the ticks: when the next frame is due less than
    ``lock`` periods after ``now``, t0 moves back so that it is due now. t0 only ever moves
    back, by at most ``lock`` periods a tick, and frames already handed out keep their
    stamps, so stamps stay increasing.
    """

    def __init__(self, rate, lock=0.5):
        self.rate, self.lock = float(rate), float(lock)
        self.t0 = None
        self.index = 0   # the next frame to hand out
        self.shift = 0.0  # how far t0 moved back in all (s)

    def start(self, now):
        """Frame 0 is due at ``now``."""
        self.t0 = float(now)

    def due(self, now):
        """The index after the last frame due at ``now`` (frames ``self.index`` up to it
        are due; the caller hands them out and sets ``self.index``)."""
        if self.t0 is None:
            self.start(now)
        early = self.t0 + self.index / self.rate - now
        if 0.0 < early < self.lock / self.rate:
            self.t0 -= early
            self.shift += early
        return max(self.index, int(math.floor((now - self.t0) * self.rate + 1e-9)) + 1)

    def stamp(self, index):
        """Frame ``index``'s time (s)."""
        return self.t0 + index / self.rate

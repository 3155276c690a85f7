"""A live stream's fits one frame late, each refitted between both neighbours.

The offline smoother (:mod:`~mirror_pose_ros.fitting.smoother`) refits a frame between
the frames before and after it. Live, the frame after is the next one: holding each
track's fit for one frame, it can be refitted between the last one sent (already
refitted) and the next frame's fit as the stream made it -- one forward sweep of the
smoother, a fixed-lag smoother of one frame. It costs a frame of latency and one refit a
track a frame (4 steps, ~1-2 ms); the stream's own fits and warm starts are unchanged
(its fitters never see the refitted states). Crowd bench PA-MPJPE, 1 / 3 people: the
live pass 14.6 / 19.9 mm, one forward sweep 12.5 / 16.1 (docs/benchmarks.md).

A held frame goes out as it was fitted where the next frame's fit of its track did not
start from it (a cold start, a reset, a new beta: a shape window, a rescale), where its
track is not in the next frame, or where nothing arrives for ``flush_s`` (:meth:`flush`).
"""

import time
from dataclasses import dataclass
from typing import Callable, Dict

import numpy as np

from mirror_pose_ros.fitting.smoother import Refit, state_of
from mirror_pose_ros.types import Observation


@dataclass
class _Held:
    event: object          # the session's Event of the frame (its result the stream's fit)
    fitter: object         # the fitter that made it
    obs: Observation       # what it was fitted to
    key: dict              # the fitter's state after it (what the next warm start is)
    since: float           # when it was held (the session's clock)


class LagSmoother:
    """One frame of lag on a live session's ``fitted`` and ``fitted_body`` events.

    Args:
        iters, weight, hidden_gain: the refit's (config ``sequence_smooth``'s keys).
        flush_s: a held frame goes out unrefined after this long without a next one.
    """

    def __init__(self, iters: int = 4, weight: float = 2.0, hidden_gain: float = 3.0,
                 flush_s: float = 0.1, clock: Callable[[], float] = time.monotonic):
        self.iters, self.weight, self.hidden_gain = iters, weight, hidden_gain
        self.flush_s, self.clock = flush_s, clock
        self.held: Dict[int, _Held] = {}
        # track -> (its last frame sent, the next frame's fit it was refitted towards)
        self.sent: Dict[int, tuple] = {}
        self.refits = 0

    def process(self, events: list, fitters: Dict[int, object],
                observations: Dict[int, Observation]) -> list:
        """A frame's events: the ``fitted`` / ``fitted_body`` ones (their track in
        ``values['track']`` or ``result.extras['track']``) held, the frame before's held
        ones of the same tracks refitted and returned, the rest passed on. ``fitters``,
        ``observations``: {track: the fitter that fitted it, its Observation}."""
        out, fits = [], {}
        for e in events:
            tid = _track(e)
            if e.kind in ('fitted', 'fitted_body') and e.result is not None and \
                    tid in fitters and tid in observations:
                fits[tid] = e
            else:
                out.append(e)
        for tid in [t for t in self.held if t not in fits]:
            out.append(self._send(tid, None))   # (its track not in this frame)
        for tid, e in fits.items():
            fitter = fitters[tid]
            if tid in self.held:
                out.append(self._send(tid, (fitter, e.result)))
            self.held[tid] = _Held(e, fitter, observations[tid],
                                   fitter.previous_state, self.clock())
        return out

    def flush(self, force: bool = False) -> list:
        """The held frames older than ``flush_s`` (every one with ``force``), unrefined."""
        now = self.clock()
        due = [t for t, h in self.held.items() if force or now - h.since >= self.flush_s]
        return [self._send(t, None) for t in due]

    def _send(self, tid, after):
        """The held event of track ``tid``, refitted where ``after`` (the fitter and
        result of the track's next frame) was warm-started from it."""
        h = self.held.pop(tid)
        nxt = None
        if after is not None and _follows(h, *after):
            nxt = after[1]
            h.event.result = self._refit(tid, h, nxt)
        self.sent[tid] = (h.event.result, nxt)
        return h.event

    def _refit(self, tid, h, nxt):
        cur = state_of(h.event.result)
        neighbours = [state_of(nxt)]
        before, towards = self.sent.get(tid, (None, None))
        if towards is not None and towards is h.event.result:  # (it led to this frame)
            neighbours.insert(0, state_of(before))
        refit = Refit(h.fitter, self.iters, self.weight, self.hidden_gain)
        fixed, data, pw = refit.data(h.obs, cur)
        self.refits += 1
        return refit.result(refit.solve(cur, data, pw, neighbours), fixed, h.event.result)


def _track(e):
    tid = e.values.get('track') if e.values else None
    if tid is None and e.result is not None:
        tid = e.result.extras.get('track')
    return tid


def _follows(held, fitter, result):
    """Whether the track's next fit started from the held frame's state, at its beta."""
    if fitter is not held.fitter or held.key is None or \
            getattr(fitter, '_before_previous', None) is not held.key:
        return False
    return np.allclose(held.event.result.real.betas, result.real.betas)

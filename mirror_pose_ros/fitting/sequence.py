"""Whole sequences: a shape-first pass for beta, the clip forwards, then backwards keeping
each frame's lower-cost fit (:func:`prefers_reverse`). One runner, :class:`SequenceRun`,
serves :meth:`Sequence.fit_sequence` (the bench, Python users) and ``mirror-pose fit``
(folders and captures, resumable per frame through :meth:`SequenceRun.state_dict`)."""

import copy
import logging
from typing import Callable, List, Optional

from mirror_pose_ros.fitting import fast
from mirror_pose_ros.fitting.batch import fit_frames
from mirror_pose_ros.fitting.smoother import TrackFrame, smooth_options, smooth_track, \
    state_from
from mirror_pose_ros.types import FitResult, Observation

LOG = logging.getLogger('mirror_pose_ros.fitting.fitter')


class SequenceRun:
    """One clip's fit, a frame at a time, resumable.

    Args:
        fitter: the :class:`~mirror_pose_ros.fitting.fitter.MirrorFitter` (its camera,
            prior and formulation set).
        observations: list of :class:`~mirror_pose_ros.types.Observation` in frame order,
            with distinct ``frame`` names.
        independent: every frame on its own (no warm start, no shape pass, no reverse).
        shape_first: frames of the shape pass (default: config ``shape_first``; only when
            the fitter learns beta, :meth:`ShapePolicy.learns_shape`).
        backward: the reverse pass (default: config ``sequence_backward``; clips of 3+
            frames), its choice over the frames within config ``sequence_backward_window``.
        smooth: once the passes are over, the kept fits smoothed between both neighbours
            (:mod:`~mirror_pose_ros.fitting.smoother`; default: config
            ``sequence_smooth``, its sweeps > 0; analytic formulations, clips of 3+
            frames) and kept again (``extras['smoothed']``).

    :meth:`run` calls ``keep(obs, result)`` for each frame's fit to keep
    (``result.extras['pass']`` says which; a reverse fit may replace a forward one),
    ``skip(obs, reason)`` for a frame the forward pass cannot fit, and ``step()`` after
    every frame of either pass, with this run's state consistent for :meth:`state_dict`.
    """

    def __init__(self, fitter, observations: List[Observation], independent: bool = False,
                 shape_first: Optional[int] = None, backward: Optional[bool] = None,
                 workers: int = 1, smooth: Optional[bool] = None):
        cfg = fitter.config
        self.workers = max(int(workers), 1)
        self.fitter, self.obs, self.independent = fitter, list(observations), independent
        seq = not independent
        self.shape_first = int(cfg.get('shape_first', 0) if shape_first is None
                               else shape_first) if seq and fitter.learns_shape() else 0
        back = bool(cfg.get('sequence_backward', False)) if backward is None else backward
        self.backward = seq and back and len(self.obs) > 2
        self.half = int(cfg.get('sequence_backward_window', 0))
        opts = smooth_options(cfg)
        on = int(opts.get('sweeps', 0)) > 0 if smooth is None else smooth
        self.smooth = opts if seq and on and len(self.obs) > 2 and \
            fast.supports(fitter.form) else None
        self.kept = {}  # frame -> its kept fit's parameters (what the smoothing starts from)
        self._extras = {}  # frame -> its kept fit's extras
        self.index = {o.frame: i for i, o in enumerate(self.obs)}
        if len(self.index) != len(self.obs):
            raise ValueError('SequenceRun: observations need distinct frame names')
        self.phase, self.betas = 'forward', None
        self.done, self.done_back = set(), set()
        self.cost = {'forward': {}, 'backward': {}}
        self.pending = {}  # reverse fits waiting for their window of costs
        self.fitted_now = 0  # frames fitted by this run (one that both passes fit: once)
        self._forward_now = set()
        self._resumed = False  # load_state_dict: continue, do not reset the fitter
        self._lockstep_back = 0  # reverse frames fitted in lockstep, not yet decided
        self._smoothed = 0  # the smoothing's progress, in frames of the clip

    @property
    def steps_total(self):
        """Frames of both passes, and of the smoothing (the progress bar's total)."""
        return len(self.obs) * ((2 if self.backward else 1) + (1 if self.smooth else 0))

    @property
    def steps_done(self):
        """Frames of both passes and of the smoothing (its sweeps' share) done so far."""
        if self.phase == 'done':
            return self.steps_total
        return len(self.done) + len(self.done_back) + self._lockstep_back + \
            self._smoothed

    def state_dict(self):
        """Everything needed to continue (with the fitter's stream state)."""
        return {'stream': self.fitter.stream_state(), 'phase': self.phase,
                'betas': self.betas, 'done': sorted(self.done),
                'done_back': sorted(self.done_back), 'cost': self.cost,
                'pending': self.pending, 'kept': self.kept}

    def load_state_dict(self, saved):
        """Continue from :meth:`state_dict` (the fitter gets its stream state back)."""
        self.phase, self.betas = saved.get('phase', 'forward'), saved.get('betas')
        if self.betas is not None:
            self.fitter.set_shape(self.betas)
        self.fitter.restore_stream_state(saved['stream'])
        self.done, self.done_back = set(saved['done']), set(saved.get('done_back', []))
        self.cost = saved.get('cost', self.cost)
        self.pending = saved.get('pending', {})
        self.kept = dict(saved.get('kept', {}))
        self._resumed = True

    def run(self, keep: Callable[[Observation, FitResult], None],
            skip: Optional[Callable[[Observation, str], None]] = None,
            step: Optional[Callable[[], None]] = None) -> None:
        """The shape pass (unless resumed past it), then the passes still to do."""
        f = self.fitter
        checks = f.restart_checks
        if self.backward:  # (the reverse pass is what undoes a wrong start here)
            f.restart_checks = ()

        def kept(obs, res):
            self.kept[obs.frame] = _record(res)
            self._extras[obs.frame] = res.extras  # (this run's only: not checkpointed)
            keep(obs, res)
        try:
            if self.phase != 'done':
                self._run(kept if self.smooth else keep, skip, step)
        finally:
            f.restart_checks = checks
        if self.smooth and self.phase != 'done':
            self._smooth(keep, step)
            self.phase = 'done'
            if step:
                step()

    def _smooth(self, keep, step=None):
        """The kept fits smoothed (:func:`~.smoother.smooth_track`) and kept again;
        ``step()`` after each frame of each sweep (nothing is kept before the end: a run
        stopped there resumes from the passes' fits)."""
        frames = [TrackFrame(i, o, state_from(*(self.kept[o.frame][k] for k in _PARAMS)))
                  for i, o in enumerate(self.obs) if o.frame in self.kept]
        self._smoothed = 0

        def progress(done, total):
            self._smoothed = done * len(self.obs) // total
            if step:
                step()
        # the stream's running beta and plane over the kept fits, whichever pass (or
        # process, ReversePass) fitted them: the same numbers in a resumed run
        LOG.info('smoothing %d fitted frames between their neighbours', len(frames))
        f = copy.copy(self.fitter)
        f.reset()
        for fr in frames:
            f._update_sequence(fr.state)
        for fr, res in zip(frames, smooth_track(f, frames, **self.smooth, progress=progress)):
            if res is None:
                continue
            rec = self.kept[fr.obs.frame]
            res.iterations, res.time_ms = rec['iterations'], rec['time_ms']
            res.extras = {**self._extras.get(fr.obs.frame, {}), **res.extras,
                          'cost': rec['cost'], 'pass': rec['pass'], 'smoothed': True}
            keep(fr.obs, res)

    def _run(self, keep, skip, step):
        f = self.fitter
        if self.shape_first and self.betas is None and len(self.obs) > 1:
            self.betas = f.estimate_shape(self.obs[:self.shape_first])
            f.set_shape(self.betas)
            f.reset()
        elif not self._resumed:
            f.reset()
        reverse = fits = None
        if self.phase == 'forward' and self.backward and self.workers == 1 and \
                not self.done and not self.done_back:
            self._both_passes(keep, skip, step)  # (a fresh run: the passes in lockstep)
        if self.phase == 'forward':
            todo = [o for o in self.obs if o.frame not in self.done]
            self._forward_now = {o.frame for o in todo}
            if self.backward and self.workers > 1 and not self.done_back:
                reverse = ReversePass(self)  # the reverse pass in a second process
            try:
                for obs in todo:
                    self._forward_frame(obs, keep, skip)
                    if step:
                        step()
                if self.backward:
                    self.phase = 'backward'
                    f.reset()  # (keeps the fixed beta)
                    if step:
                        step()
                fits = None if reverse is None else reverse.results()
            finally:
                if reverse is not None:
                    reverse.close()
        if self.phase == 'backward':
            for obs in [o for o in self.obs[::-1] if o.frame not in self.done_back]:
                if fits is not None and obs.frame in fits:
                    self._backward_frame(obs, keep, fitted=fits[obs.frame])
                else:
                    self._backward_frame(obs, keep)
                if step:
                    step()

    def _both_passes(self, keep, skip, step):
        """The forward and the reverse pass in one loop, frame k of each solved together
        (:func:`~.batch.fit_frames`: the two warm solves as one, ~1.3x one's numpy calls).
        The reverse pass's stream is a reset copy of the fitter, as the pass starts after
        the forward one (the fixed beta kept), so the fits are the sequential ones; its
        choices (:meth:`_decide`) are made once both passes are over, and the fitter is
        left as the reverse pass leaves it. ``state_dict`` during the loop holds the
        forward pass alone (a resumed run fits the reverse pass again, the same fits)."""
        f = self.fitter
        twin = copy.copy(f)  # (shares the model, camera and config; its own stream)
        twin.reset()
        n, back = len(self.obs), {}
        self._forward_now = {o.frame for o in self.obs}
        for k, obs in enumerate(self.obs):
            rev = self.obs[n - 1 - k]
            res, res_back = fit_frames([(f, obs, f.previous_state),
                                        (twin, rev, twin.previous_state)])
            self._forward_frame(obs, keep, skip, res)
            if isinstance(res_back, ValueError):
                twin.previous_state = None  # (the reverse pass's outcome: none here)
                res_back = None
            back[rev.frame] = res_back
            self._lockstep_back = len(back)
            if step:
                step()
        self.phase = 'backward'
        f.__dict__.update(twin.__dict__)  # (the fitter as after a sequential reverse pass)
        for obs in self.obs[::-1]:
            self._backward_frame(obs, keep, fitted=back[obs.frame])
            self._lockstep_back -= 1  # (now in done_back)

    def _forward_frame(self, obs, keep, skip, res=None):
        """One forward frame; ``res``: its fit (or the ValueError it raised) where it was
        fitted already."""
        f = self.fitter
        prev = None if self.independent else f.previous_state
        try:
            if res is None:
                res = f.fit_frame(obs, prev)
            elif isinstance(res, ValueError):
                raise res
        except ValueError as exc:
            LOG.warning('frame %s skipped: %s', obs.frame, exc)
            f.previous_state = None
            if skip:
                skip(obs, str(exc))
        else:
            res.extras['pass'] = 'forward'
            self.cost['forward'][obs.frame] = res.extras['cost']
            self.fitted_now += 1
            keep(obs, res)
        if self.independent:
            f.reset()
        self.done.add(obs.frame)

    def _backward_frame(self, obs, keep, fitted=False):
        """One reverse frame; ``fitted``: its fit from a :class:`ReversePass` (None where
        it could not be fitted) instead of fitting it here."""
        f = self.fitter
        try:
            if fitted is False:
                res = f.fit_frame(obs, f.previous_state)
            elif fitted is None:
                raise ValueError('not fitted')
            else:
                res = fitted
        except ValueError:
            f.previous_state = None  # the forward pass's outcome stands
        else:
            res.extras['pass'] = 'backward'
            self.fitted_now += int(obs.frame not in self._forward_now)
            self.cost['backward'][obs.frame] = res.extras['cost']
            self.pending[obs.frame] = res
        i = self.index[obs.frame]
        if i + self.half < len(self.obs):  # its window's last reverse cost is in
            self._decide(i + self.half, keep)
        if i == 0:  # the pass is over: the frames whose windows reach below 0
            for j in range(min(self.half, len(self.obs))):
                self._decide(j, keep)
        self.done_back.add(obs.frame)

    def _decide(self, i, keep):
        """Keep frame i's reverse fit where the reverse pass's cost, summed over the frames
        within ``half`` of it, is lower (or the forward pass has no fit of it)."""
        res = self.pending.pop(self.obs[i].frame, None)
        if res is None:
            return
        lo = max(i - self.half, 0)
        names = [o.frame for o in self.obs[lo:i + self.half + 1]]  # the window only
        if prefers_reverse([self.cost['forward'].get(n) for n in names],
                           [self.cost['backward'].get(n) for n in names], i - lo, self.half):
            keep(self.obs[i], res)


def reverse_fits(fitter, observations):
    """The reverse pass alone: {frame: FitResult or None}, from a reset stream (the fixed
    beta kept), exactly as :meth:`SequenceRun.run` fits it after the forward pass."""
    fitter.reset()
    fits = {}
    for obs in observations[::-1]:
        try:
            fits[obs.frame] = fitter.fit_frame(obs, fitter.previous_state)
        except ValueError:
            fitter.previous_state = None
            fits[obs.frame] = None
    return fits


class ReversePass:
    """The reverse pass of a :class:`SequenceRun` in a forked process, while this one
    fits the forward pass. After the shape pass the two passes share nothing but the fixed
    beta (the reverse one starts from a reset stream), so the fits are the ones a single
    process makes, on two cores. Fork only (the child inherits the fitter, nothing is
    pickled but the results); :meth:`results` is None where fork is unavailable or the
    child failed, and the caller then fits the pass itself."""

    def __init__(self, run):
        import multiprocessing as mp
        self.proc = self.conn = None
        try:
            ctx = mp.get_context('fork')
        except ValueError:
            return
        parent, child = ctx.Pipe(duplex=False)
        obs = list(run.obs)
        fitter = run.fitter

        def target():
            import os
            import signal

            import torch
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides
            # one intra-op thread: a fork inherits the parent's OpenMP pool but not its
            # threads, and the child's first parallel region then waited forever (a
            # Python caller with torch's default threads; the CLI sets one)
            torch.set_num_threads(1)
            try:
                child.send(('ok', reverse_fits(fitter, obs)))
            except BaseException as exc:  # noqa: BLE001 - reported to the parent
                child.send(('error', repr(exc)))
            finally:
                child.close()
                os._exit(0)
        self.proc = ctx.Process(target=target, daemon=True)
        self.proc.start()
        child.close()
        self.conn = parent

    def results(self):
        """{frame: FitResult or None}, or None (fit the pass here)."""
        if self.proc is None:
            return None
        try:
            status, value = self.conn.recv()
        except (EOFError, OSError):
            LOG.warning('reverse pass worker died: fitting the pass here')
            return None
        if status != 'ok':
            LOG.warning('reverse pass worker failed (%s): fitting the pass here', value)
            return None
        return value

    def close(self):
        """Stop the worker (if still running) and reap it."""
        if self.proc is None:
            return
        if self.proc.is_alive():
            self.proc.terminate()
        self.proc.join(timeout=5)
        self.conn.close()
        self.proc = None


class Sequence:
    """:meth:`fit_sequence`, mixed into :class:`~mirror_pose_ros.fitting.fitter.
    MirrorFitter`."""

    def fit_sequence(self, observations: List[Observation], independent: bool = False,
                     progress: Optional[Callable[[], None]] = None,
                     shape_first: Optional[int] = None,
                     backward: Optional[bool] = None,
                     workers: int = 1,
                     smooth: Optional[bool] = None,
                     passes: Optional[list] = None) -> List[Optional[FitResult]]:
        """Fit frames in order; warm-started unless ``independent``. Returns FitResults
        (None for a frame that cannot be fitted: the warm start resets there).

        ``shape_first`` (default: config ``shape_first``; reflect sequences only): a first
        warm-started pass over that many frames estimates beta (the shape windows), then
        the whole sequence is fitted with that one beta fixed. Live streams cannot look
        ahead and refine beta as they go; each change of beta rescales the scene, so a
        sequence fitted offline is more consistent with one shape throughout.
        ``backward`` (default: config ``sequence_backward``; warm-started sequences of 3+
        frames): also fit the frames in reverse order, warm-started from the end, and keep
        for each frame the pass of lower cost (data and priors, no temporal terms) summed
        over the frames within ``sequence_backward_window`` of it (0: that frame alone; a
        window switches passes less often, so fewer seams). A warm start carries a wrong
        early solution forward for many frames (a cold fit of an ambiguous first frame);
        the reverse pass starts from frames where the track has settled. Doubles the
        fitting time; ``extras['pass']`` says which pass a frame took. ``workers`` 2 fits
        the reverse pass in a second process (:class:`ReversePass`), with the same results.
        ``smooth`` (default: config ``sequence_smooth``): then each frame refitted between
        both neighbours (:mod:`~mirror_pose_ros.fitting.smoother`). ``passes``: a list
        filled with the fits as the passes left them, before the smoothing (None for a
        frame not fitted; the returned fits where nothing was smoothed).
        """
        if len({o.frame for o in observations}) != len(observations) or \
                not all(o.frame for o in observations):
            observations = [_named(o, i) for i, o in enumerate(observations)]
        run = SequenceRun(self, observations, independent, shape_first, backward, workers,
                          smooth)
        results = [None] * len(observations)
        given = self.fixed_betas

        def keep(obs, res):
            results[run.index[obs.frame]] = res
            if passes is not None and not res.extras.get('smoothed'):
                passes[run.index[obs.frame]] = res
        if passes is not None:
            passes[:] = [None] * len(observations)
        try:
            run.run(keep, step=None if progress is None else
                    lambda: run.phase == 'forward' and progress())  # forward frames only
        finally:
            if run.betas is not None:
                self.set_shape(given)
        return results


def _record(res: FitResult) -> dict:
    """A kept fit's parameters and figures as plain numbers (checkpoints: a resumed run
    smooths from the same numbers)."""
    b = res.real
    return {'betas': [float(v) for v in b.betas],
            'global_orient': [float(v) for v in b.global_orient],
            'body_pose': [float(v) for v in b.body_pose],
            'transl': [float(v) for v in b.transl],
            'plane': None if res.plane_normal is None else
            [float(v) for v in res.plane_normal] + [float(res.plane_offset)],
            'pass': res.extras.get('pass'), 'cost': res.extras.get('cost'),
            'iterations': int(res.iterations), 'time_ms': float(res.time_ms)}


_PARAMS = ('betas', 'global_orient', 'body_pose', 'transl', 'plane')  # a record's, in order


def _named(obs, i):
    import dataclasses
    return dataclasses.replace(obs, frame=f'{i:06d}')


def prefers_reverse(forward, reverse, t, half):
    """Whether frame t takes the reverse pass's fit: it has one, and the forward pass has
    none or a higher cost summed over the frames within ``half`` of t. forward, reverse:
    per-frame costs in frame order, None where a pass has no fit (counted as infinite)."""
    if reverse[t] is None:
        return False
    if forward[t] is None:
        return True
    lo, hi = max(t - half, 0), t + half + 1

    def total(costs):
        return sum(float('inf') if c is None else c for c in costs[lo:hi])
    return total(reverse) < total(forward)

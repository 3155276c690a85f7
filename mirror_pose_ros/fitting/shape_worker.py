"""A live stream's body shape, estimated beside it in a worker process.

The scale of a mirror capture lives in beta alone (scaling the body, its distance and the
mirror's by one factor leaves every image point in place), and the live shape windows
(:meth:`MirrorFitter._shape_window`) see whichever frames the stream had time to fit: a
run that skipped other frames during its cold start locked another stature (seed 0,
300 frames: 1.588-1.629 m over four demo runs, MRPE 27-104 mm). Here the stream's first
``frames`` observations, as received, go to a worker process that runs the offline shape
pass on them (:meth:`MirrorFitter.estimate_shape`, as ``fit_sequence``'s ``shape_first``
does); the beta it returns is adopted at the first observation stamped ``delay_s`` after
the last of them, or (live) at the first one after the worker is done, if later. The
locked stature then depends on the observations alone, equals what the offline fit of the
same frames finds, and a replay (which waits for the worker at the due frame) reproduces
it at the same frame.

The worker's cost (~0.45 s of one core for 15 frames) runs on the other core while the
stream goes on with the windows' provisional beta.
"""

import multiprocessing as mp
import os
import signal

import numpy as np
import torch


def _serve(conn, model_path):
    """Worker process: load the body model once, then answer estimate requests until the
    pipe closes: (K (3, 3), method, normal prior (3,) or None, height or None, config,
    [(real, mirror, (w, h), stamp)]) -> ('ok', betas (1, S)) or ('error', text)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when it ends
    try:  # below the stream's own processes: it takes the CPU they leave
        os.nice(10)
    except (AttributeError, OSError):
        pass
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.fitting.fitter import MirrorFitter
    from mirror_pose_ros.types import Camera, Observation
    torch.set_num_threads(1)
    model = load_body_model(model_path)
    conn.send(('ready', None))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request is None:
            return
        try:
            K, method, prior, height, config, frames = request
            fitter = MirrorFitter(model, Camera(np.asarray(K)), method, normal_prior=prior,
                                  height=height, config=config)
            obs = [Observation(real=r, mirror=m, image_size=s, stamp=t)
                   for r, m, s, t in frames]
            conn.send(('ok', fitter.estimate_shape(obs).double().numpy()))
        except Exception as exc:  # noqa: BLE001 -- reported to the stream, which goes on
            conn.send(('error', f'{type(exc).__name__}: {exc}'))


class ShapeWorker:
    """One worker process that runs shape passes (:meth:`MirrorFitter.estimate_shape`).

    Args:
        model_path: the body model file the stream uses (None: the embedded model).
    The process starts at once (it loads torch and the model, ~1-2 s) and ends with
    :meth:`close`, when the owner exits, or when its pipe closes.
    """

    def __init__(self, model_path=None):
        ctx = mp.get_context('spawn')  # no fork of a process with middleware threads
        self._conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, model_path), daemon=True,
                                name='mirror_pose_shape_worker')
        self.proc.start()
        child.close()
        self._ready = False
        self._busy = False

    def submit(self, fitter, observations):
        """Start a shape pass over ``observations`` (Observations) with ``fitter``'s
        camera, method, mirror-normal prior, stature and config. One at a time."""
        if self._busy:
            raise RuntimeError('ShapeWorker: a shape pass is already running')
        frames = [(o.real, o.mirror, o.image_size, o.stamp) for o in observations]
        prior = None if fitter.normal_prior is None else np.asarray(fitter.normal_prior)
        self._conn.send((np.asarray(fitter.camera.K), fitter.method, prior, fitter.height,
                         fitter.config, frames))
        self._busy = True

    def result(self, timeout=0.0):
        """The submitted pass's betas (1, S) once done; None while it runs (after waiting up
        to ``timeout`` s). Raises RuntimeError if the pass failed or the worker died."""
        if not self._busy:
            raise RuntimeError('ShapeWorker: nothing submitted')
        while True:
            if not self._conn.poll(timeout):
                if not self.proc.is_alive():
                    self._busy = False
                    raise RuntimeError(f'shape worker exited (code {self.proc.exitcode})')
                return None
            try:
                kind, value = self._conn.recv()
            except (EOFError, OSError) as exc:
                self._busy = False
                raise RuntimeError(f'shape worker lost: {exc}') from exc
            if kind == 'ready':
                self._ready = True
                continue  # the answer is still to come
            self._busy = False
            if kind == 'error':
                raise RuntimeError(f'shape pass failed: {value}')
            return value

    def cancel(self):
        """Forget a running pass (its answer, when it comes, is read and dropped)."""
        if self._busy:
            try:
                while self.result(timeout=30.0) is None:
                    pass
            except RuntimeError:
                pass

    def close(self):
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=5)
        self._conn.close()


class LiveShape:
    """When a live stream's beta is estimated and adopted (ROS-free; the fitting node
    calls :meth:`observe` with every valid observation it receives, fitted or skipped).

    Args:
        worker: a :class:`ShapeWorker` (or any object with its submit/result/cancel).
        frames: observations the shape pass runs on (the stream's first).
        delay_s: the beta is adopted at the first observation stamped this long after
            the last of them (stamps, not arrival: a replay adopts it at the same frame).
        wait: at that frame, wait for the worker if it is not done (deterministic replays;
            the stream stalls meanwhile). Off (live): adopt it at the first observation
            after it is done.
        timeout_s: with ``wait``, give up after this long (the windows' beta stays).
    """

    def __init__(self, worker, frames=15, delay_s=0.5, wait=False, timeout_s=30.0):
        if frames < 2:
            raise ValueError(f'LiveShape: frames must be at least 2, got {frames}')
        self.worker, self.frames, self.delay_s = worker, int(frames), float(delay_s)
        self.wait, self.timeout_s = bool(wait), float(timeout_s)
        self.state = None
        self.reset()

    def reset(self):
        """A new stream: collect its first frames again."""
        if self.state == 'estimating':
            self.worker.cancel()
        self.buffer = []
        self.due = None     # stamp from which the beta applies
        self.state = 'collecting'  # -> estimating -> adopted (or failed)
        self.betas = None
        self._late = False  # the due frame passed before the worker answered

    def observe(self, fitter, obs):
        """Called before ``obs`` (an Observation) is fitted or skipped. Returns None, or
        an event for the log: ('submitted', n) when the shape pass starts, ('adopted',
        stature m) when ``fitter`` takes its beta, ('late', stature m) when it does so after
        the due frame (live, the worker was slow), ('failed', reason)."""
        if self.state == 'collecting':
            self.buffer.append(obs)
            if len(self.buffer) < self.frames:
                return None
            try:
                self.worker.submit(fitter, self.buffer)
            except (OSError, RuntimeError, ValueError) as exc:  # the worker is gone
                self.state, self.buffer = 'failed', []
                return ('failed', f'shape worker unavailable: {exc}')
            self.due = self.buffer[-1].stamp + self.delay_s
            self.buffer = []
            self.state = 'estimating'
            return ('submitted', self.frames)
        if self.state != 'estimating' or obs.stamp < self.due - 1e-4:  # (stamp round-off)
            return None
        try:
            betas = self.worker.result(timeout=self.timeout_s if self.wait else 0.0)
        except RuntimeError as exc:
            self.state = 'failed'
            return ('failed', str(exc))
        if betas is None:
            if self.wait:
                self.state = 'failed'
                return ('failed', f'no answer within {self.timeout_s:.0f} s')
            self._late = True
            return None
        try:
            fitter.adopt_shape(betas)
        except ValueError as exc:
            self.state = 'failed'
            return ('failed', str(exc))
        self.state, self.betas = 'adopted', betas
        stature = float(fitter.stature(torch.as_tensor(betas, dtype=torch.float64))[0])
        return ('late' if self._late else 'adopted', stature)

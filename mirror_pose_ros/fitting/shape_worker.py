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

import os
import signal
import subprocess
import sys
from multiprocessing.connection import Connection

import numpy as np
import torch


def _serve(conn_in, conn_out, model_path):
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
    conn_out.send(('ready', None))
    while True:
        try:
            request = conn_in.recv()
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
            answer = ('ok', fitter.estimate_shape(obs).double().numpy())
        except Exception as exc:  # noqa: BLE001 -- reported to the stream, which goes on
            answer = ('error', f'{type(exc).__name__}: {exc}')
        try:
            conn_out.send(answer)
        except OSError:  # the stream is gone
            return


class ShapeWorker:
    """One worker process that runs shape passes (:meth:`MirrorFitter.estimate_shape`).

    Args:
        model_path: the body model file the stream uses (None: the embedded model).
    The process (``python -m mirror_pose_ros.fitting.shape_worker``, two pipes) starts at
    once, loads torch and the model (~1-2 s), and ends with :meth:`close` or when the
    owner's end of its pipe closes (the owner exited). A subprocess rather than
    multiprocessing's spawn, which re-runs the owner's main script in the child.
    """

    def __init__(self, model_path=None):
        to_child, from_parent = os.pipe()[::-1]
        to_parent, from_child = os.pipe()[::-1]
        try:
            self.proc = subprocess.Popen(
                [sys.executable, '-m', 'mirror_pose_ros.fitting.shape_worker',
                 str(from_parent), str(to_parent), model_path or ''],
                pass_fds=(from_parent, to_parent), stdin=subprocess.DEVNULL)
        except BaseException:
            for fd in (to_child, from_parent, to_parent, from_child):
                os.close(fd)
            raise
        os.close(from_parent)
        os.close(to_parent)
        self._out = Connection(to_child, readable=False)
        self._in = Connection(from_child, writable=False)
        self._busy = False
        self._discard = 0  # answers of cancelled passes still to come

    def submit(self, fitter, observations):
        """Start a shape pass over ``observations`` (Observations) with ``fitter``'s
        camera, method, mirror-normal prior, stature and config. One at a time. Raises
        OSError when the worker is gone."""
        if self._busy:
            raise RuntimeError('ShapeWorker: a shape pass is already running')
        frames = [(o.real, o.mirror, o.image_size, o.stamp) for o in observations]
        prior = None if fitter.normal_prior is None else np.asarray(fitter.normal_prior)
        self._out.send((np.asarray(fitter.camera.K), fitter.method, prior, fitter.height,
                        fitter.config, frames))
        self._busy = True

    def result(self, timeout=0.0):
        """The submitted pass's betas (1, S) once done; None while it runs (after waiting up
        to ``timeout`` s). Raises RuntimeError if the pass failed or the worker died."""
        if not self._busy:
            raise RuntimeError('ShapeWorker: nothing submitted')
        while True:
            try:
                ready = self._in.poll(timeout)
                kind, value = self._in.recv() if ready else (None, None)
            except (EOFError, OSError) as exc:
                self._busy = False
                raise RuntimeError(f'shape worker lost (exit code {self.proc.poll()}): '
                                   f'{exc or "end of pipe"}') from exc
            if kind is None:
                return None
            if kind == 'ready':
                continue  # loaded; the answer is still to come
            if self._discard:  # a cancelled pass's answer
                self._discard -= 1
                continue
            self._busy = False
            if kind == 'error':
                raise RuntimeError(f'shape pass failed: {value}')
            return value

    def cancel(self):
        """Forget the running pass, at once: its answer, when it comes, is dropped."""
        if self._busy:
            self._busy = False
            self._discard += 1

    def close(self):
        """Stop the worker (asked to end, then terminated after 5 s)."""
        try:
            self._out.send(None)
        except (OSError, ValueError):
            pass
        for conn in (self._out, self._in):
            conn.close()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            self.proc.wait(timeout=5)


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


def main(argv=None):
    """``python -m mirror_pose_ros.fitting.shape_worker FD_IN FD_OUT [MODEL]`` (started by
    :class:`ShapeWorker`)."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (2, 3):
        sys.exit('usage: python -m mirror_pose_ros.fitting.shape_worker FD_IN FD_OUT '
                 '[MODEL] (started by ShapeWorker, not by hand)')
    _serve(Connection(int(argv[0]), writable=False), Connection(int(argv[1]), readable=False),
           (argv[2] if len(argv) == 3 else '') or None)


if __name__ == '__main__':
    main()

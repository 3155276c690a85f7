"""A live stream's body shape, estimated beside it in a worker process.

The scale of a mirror capture lives in beta alone (scaling the body, its distance and the
mirror's by one factor leaves every image point in place), and the live shape windows
(:meth:`MirrorFitter._shape_window`) see whichever frames the stream had time to fit: a
run that skipped other frames during its cold start locked another stature (seed 0,
300 frames: 1.588-1.629 m over four demo runs, MRPE 27-104 mm). Here the stream's first
``frames`` observations, as received (fitted or skipped), go to a worker process that runs
the offline shape pass on them (:meth:`MirrorFitter.estimate_shape`, as ``fit_sequence``'s
``shape_first`` does), each fitted as it arrives, with the stream's calibration as it was
at that frame; the beta it returns is adopted at the first observation stamped ``delay_s``
after the last of them, or (live) at the first one after the worker is done, if later. The
locked stature then depends on the observations alone, equals what the offline fit of the
same frames finds (with the same camera), and a replay (which waits for the worker at the
due frame) reproduces it at the same frame.

The worker's cost (~0.45 s of one core for 15 frames) runs on the other core, at nice 10,
while the stream goes on with the windows' provisional beta.
"""

import os
import signal
import subprocess
import sys
from multiprocessing.connection import Connection

import numpy as np
import torch


def _serve(conn_in, conn_out, model_path):
    """Worker process: load the body model once, then run shape passes until the pipe
    closes. Requests: ('begin', K (3, 3), method, normal prior (3,) or None, height or
    None, config) starts a pass; ('calib', K, prior) the stream's new calibration;
    ('frame', real, mirror, (w, h), stamp) one more observation, fitted at once;
    ('end',) -> answers ('ok', betas (1, S)) or ('error', text); None: exit."""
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
    try:
        conn_out.send(('ready', None))  # (the owner may wait for it: ShapeWorker.ready)
    except OSError:
        return
    fitter, error = None, None
    while True:
        try:
            request = conn_in.recv()
        except (EOFError, OSError):
            return
        if request is None:
            return
        kind, args = request[0], request[1:]
        try:
            if kind == 'begin':
                fitter, error = None, None
                K, method, prior, height, config = args
                fitter = MirrorFitter(model, Camera(np.asarray(K)), method,
                                      normal_prior=prior, height=height, config=config)
                fitter.reset()
            elif error is not None or fitter is None:
                pass  # the pass already failed (or never began): answered at its end
            elif kind == 'calib':
                fitter.set_camera(Camera(np.asarray(args[0])))
                fitter.normal_prior = args[1]
            elif kind == 'frame':
                real, mirror, size, stamp = args
                fitter.shape_pass_add(Observation(real=real, mirror=mirror,
                                                  image_size=size, stamp=stamp))
        except Exception as exc:  # noqa: BLE001 -- reported to the stream, which goes on
            error = f'{type(exc).__name__}: {exc}'
        if kind != 'end':
            continue
        try:
            if error is None and fitter is None:
                error = 'no pass begun'
            answer = ('error', error) if error else ('ok', fitter.shape_pass_end().double()
                                                     .numpy())
        except Exception as exc:  # noqa: BLE001
            answer = ('error', f'{type(exc).__name__}: {exc}')
        fitter, error = None, None
        try:
            conn_out.send(answer)
        except OSError:  # the stream is gone
            return


class ShapeWorker:
    """One worker process that runs shape passes (:meth:`MirrorFitter.estimate_shape`),
    fitting each frame as it is sent (:meth:`begin`, :meth:`add`, :meth:`end`; or
    :meth:`submit` for a list), so that little is left to do when the last one comes.

    Args:
        model_path: the body model file the stream uses (None: the embedded model).
    The process (``python -m mirror_pose_ros.fitting.shape_worker``, two pipes) starts at
    once, loads torch and the model (~1 s), and ends with :meth:`close` or when the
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
        self._open = False  # a pass begun, not yet ended
        self._busy = False  # a pass ended, its answer not yet read
        self._discard = 0   # answers of cancelled passes still to come
        self._calib = None  # (K, prior) the open pass was last sent
        self._ready = False  # the worker has loaded torch and the model

    def ready(self, timeout=0.0):
        """Whether the worker has loaded torch and the model (waiting up to ``timeout``
        s): its ~1 s of loading competes with a stream's first frames on a small machine,
        so the fitting node subscribes to the stream after it. False if the worker died."""
        if not self._ready and not self._busy:
            try:
                if self._in.poll(timeout):
                    kind, _ = self._in.recv()
                    self._ready = kind == 'ready'
            except (EOFError, OSError):
                return False
        return self._ready

    @staticmethod
    def _calibration(fitter):
        prior = None if fitter.normal_prior is None else np.asarray(fitter.normal_prior)
        return np.asarray(fitter.camera.K), prior

    def begin(self, fitter):
        """Start a shape pass with ``fitter``'s camera, method, mirror-normal prior,
        stature and config. One at a time. Raises OSError when the worker is gone."""
        if self._open or self._busy:
            raise RuntimeError('ShapeWorker: a shape pass is already running')
        K, prior = self._calib = self._calibration(fitter)
        self._out.send(('begin', K, fitter.method, prior, fitter.height, fitter.config))
        self._open = True

    def add(self, fitter, obs):
        """One more observation for the open pass (fitted in the worker at once). A change
        of ``fitter``'s camera or normal prior since the last call goes first."""
        if not self._open:
            raise RuntimeError('ShapeWorker: no shape pass begun')
        K, prior = self._calibration(fitter)
        old_K, old_prior = self._calib
        if not np.array_equal(K, old_K) or (prior is None) != (old_prior is None) or (
                prior is not None and not np.array_equal(prior, old_prior)):
            self._out.send(('calib', K, prior))
            self._calib = (K, prior)
        self._out.send(('frame', obs.real, obs.mirror, obs.image_size, obs.stamp))

    def end(self):
        """Close the open pass; its beta comes through :meth:`result`."""
        if not self._open:
            raise RuntimeError('ShapeWorker: no shape pass begun')
        self._out.send(('end',))
        self._open, self._busy = False, True

    def submit(self, fitter, observations):
        """A whole pass over ``observations`` (Observations): begin, add each, end."""
        self.begin(fitter)
        for obs in observations:
            self.add(fitter, obs)
        self.end()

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
            if kind == 'ready':  # (not read by ready(): the load announcement)
                self._ready = True
                continue
            if self._discard:  # a cancelled pass's answer
                self._discard -= 1
                continue
            self._busy = False
            if kind == 'error':
                raise RuntimeError(f'shape pass failed: {value}')
            return value

    def cancel(self):
        """Forget the running pass, at once: its answer, when it comes, is dropped."""
        if self._open:
            try:
                self.end()
            except OSError:
                self._open, self._busy = False, True
        if self._busy:
            self._busy = False
            self._discard += 1

    def close(self, grace_s=5.0):
        """Stop the worker: asked to end (after the pass it is in), then terminated after
        ``grace_s`` seconds."""
        try:
            self._out.send(None)
        except (OSError, ValueError):
            pass
        for conn in (self._out, self._in):
            conn.close()
        try:
            self.proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            self.proc.wait(timeout=5)


class LiveShape:
    """When a live stream's beta is estimated and adopted (ROS-free; the fitting node
    calls :meth:`observe` with every valid observation it receives, fitted or skipped).

    Args:
        worker: a :class:`ShapeWorker` (or any object with its begin/add/end/result/
            cancel).
        frames: observations the shape pass runs on (the stream's first).
        delay_s: the beta is adopted at the first observation stamped this long after
            the last of them (stamps, not arrival: a replay adopts it at the same frame).
        wait: at that frame, wait for the worker if it is not done (deterministic replays;
            the stream stalls meanwhile). Off (live): adopt it at the first observation
            after it is done.
        timeout_s: with ``wait``, give up after this long (the windows' beta stays).
    """

    def __init__(self, worker, frames=15, delay_s=0.3, wait=False, timeout_s=30.0):
        if frames < 2:
            raise ValueError(f'LiveShape: frames must be at least 2, got {frames}')
        self.worker, self.frames, self.delay_s = worker, int(frames), float(delay_s)
        self.wait, self.timeout_s = bool(wait), float(timeout_s)
        self.state = None
        self.reset()

    def reset(self):
        """A new stream: collect its first frames again."""
        if self.state == 'estimating' or (self.state == 'collecting' and self.sent):
            self.worker.cancel()
        self.sent = 0       # observations sent to the worker's pass
        self.due = None     # stamp from which the beta applies
        self.state = 'collecting'  # -> estimating -> adopted (or failed)
        self._late = False  # the due frame passed before the worker answered

    def observe(self, fitter, obs):
        """Called before ``obs`` (an Observation) is fitted or skipped. Returns None, or
        an event for the log: ('submitted', n) when the last of the pass's n frames is
        sent, ('adopted', stature m) when ``fitter`` takes its beta, ('late', stature m)
        when it does so after the due frame (live, the worker was slow), ('failed',
        reason)."""
        if self.state == 'collecting':
            try:
                if self.sent == 0:
                    self.worker.begin(fitter)
                self.worker.add(fitter, obs)
                self.sent += 1
                if self.sent < self.frames:
                    return None
                self.worker.end()
            except (OSError, RuntimeError, ValueError) as exc:  # the worker is gone
                self.state = 'failed'
                return ('failed', f'shape worker unavailable: {exc}')
            self.due = obs.stamp + self.delay_s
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
        self.state = 'adopted'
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

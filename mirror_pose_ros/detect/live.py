"""Live detection without a backlog: a one-frame mailbox and the detector's figures.

A camera delivers frames faster than a CPU detector may run. Queueing them would add a
frame period of latency per queued frame, for ever; the detector must instead always take
the newest frame and drop the ones it had no time for, counting them.

:class:`Mailbox`: ``put(item)`` replaces an unread item (counted in ``dropped``);
``take(timeout)`` returns the newest item once, or None. :class:`DetectorStats`: frames
in/out, dropped, time per frame (median and p99 of the last 300), frames per second.
Thread-safe; no ROS.
"""

import threading
import time
from collections import deque


class Mailbox:
    """Holds at most one item: the newest."""

    def __init__(self):
        self._item = None
        self._cond = threading.Condition()
        self.received = self.dropped = 0
        self.closed = False

    def put(self, item):
        """Leave ``item``; an unread earlier one is dropped (and counted)."""
        with self._cond:
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self.received += 1
            self._cond.notify()

    def take(self, timeout=None):
        """The newest item (once), or None after ``timeout`` s or once closed."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._item is not None or self.closed,
                                       timeout):
                return None
            item, self._item = self._item, None
            return item

    def close(self):
        """Wake and stop whoever waits in take()."""
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class DetectorStats:
    """Figures of a live detector: ``add(ms, latency_ms, stages)`` per processed frame."""

    def __init__(self, window=300):
        self.ms, self.latency = deque(maxlen=window), deque(maxlen=window)
        self.stages = {}  # stage name -> deque of ms (wait, decode, detect)
        self.window = window
        self.processed = 0
        self.t0 = time.monotonic()
        self._lock = threading.Lock()

    def add(self, ms, latency_ms, stages=None):
        """One processed frame: its time in the node (receipt to publish), the latency
        from its stamp to publish, and ``stages`` {name: ms}."""
        with self._lock:
            self.ms.append(ms)
            self.latency.append(latency_ms)
            for name, v in (stages or {}).items():
                self.stages.setdefault(name, deque(maxlen=self.window)).append(v)
            self.processed += 1

    def summary(self, mailbox=None):
        """Dict of the figures (strings of numbers, as diagnostics carry them)."""
        import numpy as np
        with self._lock:
            ms, lat = list(self.ms), list(self.latency)
            stages = {k: list(v) for k, v in self.stages.items()}
            n = self.processed
        out = {'frames_out': str(n), 'fps': f'{n / max(time.monotonic() - self.t0, 1e-9):.1f}'}
        if ms:
            out.update(detect_ms_p50=f'{np.median(ms):.1f}',
                       detect_ms_p99=f'{np.percentile(ms, 99):.1f}',
                       latency_ms_p50=f'{np.median(lat):.1f}',
                       latency_ms_p99=f'{np.percentile(lat, 99):.1f}')
        for name, v in stages.items():
            out[f'{name}_ms_p50'] = f'{np.median(v):.1f}'
            out[f'{name}_ms_p99'] = f'{np.percentile(v, 99):.1f}'
        if mailbox is not None:
            out.update(frames_in=str(mailbox.received), dropped=str(mailbox.dropped))
        return out

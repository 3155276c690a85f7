"""A batch of clips on Dask's ``distributed`` (``mirror-pose batch``).

Why Dask: the work is large independent tasks (a clip is seconds to minutes of CPU-bound
torch), results are files, and the engine must be a pip install that runs a local cluster
by itself and joins a real one with an address. ``distributed`` is pure Python, starts a
2-worker local cluster in ~2 s, reschedules the tasks of a worker that dies, retries
failing tasks a bounded number of times, and binds wherever it is told (here 127.0.0.1).
Ray would do as well at scale, but is a large binary wheel with its own object store and
dashboard processes, none of which this workload needs.

Each clip is one task (:func:`~mirror_pose_ros.batch.clip.fit_clip`), writing its folder
under ``out`` atomically; a clip already done with the same options is skipped, so a rerun
after any interruption fits only what is missing.
"""

import json
import logging
import time
from pathlib import Path

from mirror_pose_ros.batch.clip import fit_clip, is_done
from mirror_pose_ros.detect.source import is_video
from mirror_pose_ros.io.annotations import atomic_write_json

LOG = logging.getLogger(__name__)
REPORT, PROGRESS = 'batch_report.json', 'batch_progress.json'


def read_inputs(paths):
    """Clips [(name, path)] from paths: annotation folders, videos, captures (.mcap), or
    manifests (.txt: one path a line, # comments; .json: a list of paths), relative to the
    manifest. Names are the folder's (its parent's for an ``annots/`` folder) or the file's stem,
    made unique with _2, _3, ... ValueError for a path that is none of these."""
    clips, names = [], {}
    for raw in paths:
        path = Path(raw)
        if path.suffix in ('.txt', '.json') and path.is_file():
            text = path.read_text()
            entries = json.loads(text) if path.suffix == '.json' else [
                ln.strip() for ln in text.splitlines() if ln.strip() and
                not ln.strip().startswith('#')]
            clips += [(n, p) for n, p in read_inputs([path.parent / e for e in entries])]
            continue
        if path.suffix == '.mcap' and path.is_file():
            base = path.stem
        elif path.is_dir():
            base = path.parent.name if path.name == 'annots' else path.name
        elif is_video(path) and path.is_file():
            base = path.stem
        else:
            raise ValueError(f'{path}: not an annotation folder, a video, a capture .mcap or '
                             'a manifest (.txt/.json)')
        clips.append((base, path))
    out = []
    for name, path in clips:
        names[name] = names.get(name, 0) + 1
        out.append((name if names[name] == 1 else f'{name}_{names[name]}', path))
    return out


def local_cluster(workers):
    """A local cluster on loopback only: ``workers`` processes of one thread each, no
    dashboard. Returns (client, cluster)."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           host='127.0.0.1', dashboard_address=None,
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_batch(inputs, out, options=None, workers=2, address=None, retries=2,
              threads=1, progress=True, on_event=None):
    """Fit every clip of ``inputs`` (see :func:`read_inputs`) into ``out/<name>/``.

    Args:
        options: fit options (:data:`~mirror_pose_ros.batch.clip.OPTION_KEYS`, and
            ``model``).
        workers: local cluster size (ignored with ``address``: an existing scheduler).
        retries: attempts after the first for a clip that fails or whose worker dies.
        threads: torch threads per worker.
        on_event: called with (client, event dict) after each clip (tests, monitors).
    Returns:
        the report (also written to ``out/batch_report.json``).
    """
    import dask
    from distributed import as_completed

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in ('distributed', 'tornado'):  # its INFO lines would drown the progress bar
        logging.getLogger(name).setLevel(logging.WARNING)
    options = dict(options or {})
    clips = read_inputs(inputs)
    rows = {name: {'name': name, 'input': str(path), 'status': 'pending'}
            for name, path in clips}
    todo = []
    for name, path in clips:
        if is_done(out / name, options):
            rows[name]['status'] = 'skipped'  # done before, with these options
        else:
            todo.append((name, path))
    t0 = time.perf_counter()
    bar = _Progress(out, len(clips), len(clips) - len(todo), progress)
    with dask.config.set({'distributed.scheduler.allowed-failures': retries}):
        client, cluster = (None, None) if not todo else (_connect(address), None) \
            if address else local_cluster(workers)
        try:
            futures = {client.submit(fit_clip, str(path), str(out / name), options, threads,
                                     key=f'fit-{name}-{time.time_ns()}', retries=retries,
                                     pure=False): name for name, path in todo}
            for future in (as_completed(futures) if futures else []):
                row = rows[futures[future]]
                _settle(row, future)
                bar.update(row)
                if on_event is not None:
                    on_event(client, dict(row))
        finally:
            bar.close()
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
    report = _report(rows, out, workers if not address else None, address,
                     time.perf_counter() - t0)
    atomic_write_json(out / REPORT, report)
    return report


def _connect(address):
    from distributed import Client
    return Client(address)


def _settle(row, future):
    """The row of a finished future: done (with its figures) or failed (with why)."""
    try:
        row.update(future.result(), status='done')
    except Exception as exc:  # noqa: BLE001 -- any failure of a clip is that clip's
        kind = type(exc).__name__
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else kind
        if kind == 'KilledWorker':
            reason = 'its worker died on every attempt'
        row.update(status='failed', reason=f'{kind}: {reason}'[:300])
        LOG.warning('clip %s failed: %s', row['name'], row['reason'])


def _report(rows, out, workers, address, seconds):
    import distributed

    values = list(rows.values())
    frames = sum(r.get('frames_fitted', 0) for r in values if r['status'] == 'done')
    return {'out': str(out.resolve()), 'engine': f'dask.distributed {distributed.__version__}',
            'workers': workers, 'address': address, 'seconds': seconds,
            'clips': len(values),
            'done': sum(r['status'] == 'done' for r in values),
            'skipped': sum(r['status'] == 'skipped' for r in values),
            'failed': sum(r['status'] == 'failed' for r in values),
            'frames_fitted': frames, 'fps': frames / seconds if seconds > 0 else None,
            'rows': values}


class _Progress:
    """A progress bar (clips, frames, frames/s, ETA, failures) and ``batch_progress.json``
    (the same figures for long runs), rewritten atomically after every clip."""

    def __init__(self, out, total, already, show):
        self.path, self.total, self.t0 = out / PROGRESS, total, time.perf_counter()
        self.done, self.frames, self.failed, self.fitted_now = already, 0, 0, 0
        self.bar = None
        if show:
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=already, unit='clip', desc='batch',
                            dynamic_ncols=True)
        self._write(None)

    def update(self, row):
        self.done += 1
        self.fitted_now += 1
        self.frames += row.get('frames_fitted', 0)
        self.failed += row['status'] == 'failed'
        if self.bar is not None:
            self.bar.set_postfix(frames=self.frames, fps=f'{self._fps() or 0:.1f}',
                                 failed=self.failed)
            self.bar.update(1)
        self._write(row)

    def _fps(self):
        elapsed = time.perf_counter() - self.t0
        return self.frames / elapsed if elapsed > 0 else None

    def _write(self, last):
        elapsed = time.perf_counter() - self.t0
        left = self.total - self.done
        rate = self.fitted_now / elapsed if elapsed > 0 and self.fitted_now else None
        atomic_write_json(self.path, {
            'clips_total': self.total, 'clips_done': self.done, 'clips_failed': self.failed,
            'frames_fitted': self.frames, 'fps': self._fps(), 'elapsed_s': elapsed,
            'eta_s': left / rate if rate else None,
            'last': None if last is None else {k: last.get(k) for k in
                                               ('name', 'status', 'reason')}})

    def close(self):
        if self.bar is not None:
            self.bar.close()

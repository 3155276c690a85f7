"""`mirror-pose batch` on a local Dask cluster of 2 workers, loopback only."""

import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest

from mirror_pose_ros.batch.run import read_inputs, run_batch
from mirror_pose_ros.offline import fit_folder, FitOptions
from mirror_pose_ros.synth.scene import make_scene
from mirror_pose_ros.synth.write import write_scene

pytestmark = pytest.mark.slow
pytest.importorskip('distributed')


@pytest.fixture(scope='module')
def clips(body_model, tmp_path_factory):
    root = tmp_path_factory.mktemp('clips')
    out = []
    for seed in (1, 2, 3):
        scene = make_scene(body_model, np.random.default_rng(seed), frames=6, motion='squat')
        out.append(write_scene(scene, root / f'clip{seed}'))
    return out


def _files(run_dir):
    run_dir = Path(run_dir)
    return {str(p.relative_to(run_dir)): json.loads(p.read_text())
            for sub in ('smpl', 'keypoints3d') for p in sorted((run_dir / sub).glob('*.json'))}


def test_batch_equals_fit_clip_by_clip_and_a_rerun_skips(body_model, clips, tmp_path):
    out = tmp_path / 'batch'
    report = run_batch(clips, out, workers=2, progress=False)
    assert report['done'] == 3 and report['failed'] == 0
    for annots in clips:
        single = tmp_path / f'single_{annots.parent.name}'
        fit_folder(annots, single, body_model, FitOptions(), progress=False)
        mine = _files(out / annots.parent.name)
        assert len(mine) == 12 and mine == _files(single)
    assert not list((out / '.partial').iterdir())
    again = run_batch(clips, out, workers=2, progress=False)
    assert again['skipped'] == 3 and again['done'] == 0
    other = run_batch(clips[:1], out, {'forward_only': True}, workers=2, progress=False)
    assert other['done'] == 1  # other options: fitted again


def test_a_corrupt_clip_is_reported_and_the_rest_complete(clips, tmp_path):
    bad = tmp_path / 'badclip'
    bad.mkdir()
    (bad / '000000.json').write_text('{"annots": 5}')
    (tmp_path / 'broken.mcap').write_bytes(b'not an mcap file')
    report = run_batch([clips[0], bad, tmp_path / 'broken.mcap'], tmp_path / 'out',
                       workers=2, retries=1, progress=False)
    rows = {r['name']: r for r in report['rows']}
    assert rows['clip1']['status'] == 'done'
    assert rows['badclip']['status'] == 'failed' and 'annots: expected a list' in \
        rows['badclip']['reason']
    assert rows['broken']['status'] == 'failed' and 'not a readable MCAP' in \
        rows['broken']['reason']
    assert not (tmp_path / 'out' / 'badclip').exists()  # nothing partial left in place
    progress = json.loads((tmp_path / 'out' / 'batch_progress.json').read_text())
    assert progress['clips_done'] == 3 and progress['clips_failed'] == 2


def test_a_killed_worker_loses_nothing_and_only_loopback_listens(clips, tmp_path):
    """SIGKILL one worker after the first clip: the scheduler moves its clip to the other
    worker (the nanny restarts the dead one) and every clip completes. Meanwhile every
    listening socket of the cluster is on loopback."""
    import psutil

    many = []
    for i in range(4):
        dst = tmp_path / 'in' / f'c{i}'
        shutil.copytree(clips[i % 3], dst)
        many.append(dst)
    seen = {'killed': None, 'listen': set()}

    def on_event(client, row):
        me = psutil.Process()
        for proc in [me] + me.children(recursive=True):
            try:
                conns = proc.net_connections(kind='inet')
            except psutil.Error:
                continue
            seen['listen'] |= {c.laddr.ip for c in conns if c.status == psutil.CONN_LISTEN}
        if seen['killed'] is None:
            pids = client.run(os.getpid)
            seen['killed'] = sorted(pids.values())[0]
            os.kill(seen['killed'], signal.SIGKILL)
    report = run_batch(many, tmp_path / 'out', workers=2, retries=3, progress=False,
                       on_event=on_event)
    assert seen['killed'] is not None
    assert report['done'] == 4, report['rows']
    assert seen['listen'] and seen['listen'] <= {'127.0.0.1', '::1'}, seen['listen']


def test_inputs_names_manifests_and_refusals(clips, tmp_path):
    manifest = tmp_path / 'list.txt'
    manifest.write_text('# clips\n' + '\n'.join(str(c) for c in clips[:2]) + '\n')
    names = [n for n, _ in read_inputs([manifest, clips[0]])]
    assert names == ['clip1', 'clip2', 'clip1_2']
    (tmp_path / 'a.mp4').write_bytes(b'')
    assert read_inputs([tmp_path / 'a.mp4']) == [('a', tmp_path / 'a.mp4')]
    with pytest.raises(ValueError, match='not an annotation folder'):
        read_inputs([tmp_path / 'missing'])


def test_a_video_in_a_batch_is_detected_then_fitted(rendered, tmp_path):
    from mirror_pose_ros.eval import metrics
    scene, _, clip = rendered
    report = run_batch([clip], tmp_path / 'out', workers=1, progress=False)
    assert report['done'] == 1, report['rows']
    folder = tmp_path / 'out' / clip.stem
    assert len(list((folder / 'annots').glob('*.json'))) == 12
    summary = json.loads((folder / 'summary.json').read_text())
    assert summary['frames_fitted'] == 12 and summary['focal_source'] == 'scene lines'
    # the bodies it wrote, against the truth (through pixels: ~30 mm PA-MPJPE on such
    # clips; a swapped or empty fit is far off)
    kp3d = np.stack([np.array(json.loads(p.read_text())[0]['keypoints3d'])[:, :3]
                     for p in sorted((folder / 'keypoints3d').glob('*.json'))])
    pa = metrics.pa_mpjpe(kp3d, scene.kp3d)
    print(f'batch: PA-MPJPE {pa.mean():.1f} mm')
    assert len(kp3d) == 12 and pa.mean() < 60.0

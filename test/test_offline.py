"""`mirror-pose fit / export-dataset / render` on synthetic clips written by the generator."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.eval import metrics
from mirror_pose_ros.eval.bench import normal_prior_for, run_method
from mirror_pose_ros.export import export_dataset
from mirror_pose_ros.fitting import checkpoint as checkpoints
from mirror_pose_ros.io.results import params_from_easymocap
from mirror_pose_ros.offline import fit_folder, FitOptions
from mirror_pose_ros.render.run import load_run, render_frame, render_run
from mirror_pose_ros.synth.scene import NoiseConfig, make_scene
from mirror_pose_ros.synth.write import write_scene

FRAMES = 12


@pytest.fixture(scope='module')
def clip(body_model, tmp_path_factory):
    scene = make_scene(body_model, np.random.default_rng(8), frames=FRAMES, motion='squat')
    root = tmp_path_factory.mktemp('clip')
    return scene, write_scene(scene, root)


@pytest.fixture(scope='module')
def run(body_model, clip, tmp_path_factory):
    scene, annots = clip
    out = tmp_path_factory.mktemp('run')
    summary = fit_folder(annots, out, body_model, FitOptions(), progress=False)
    return out, summary


def _kp3d(run_dir):
    return np.stack([np.array(json.load(open(p))[0]['keypoints3d'])[:, :3]
                     for p in sorted((Path(run_dir) / 'keypoints3d').glob('*.json'))])


def test_fit_reproduces_the_bench_sequence_accuracy(body_model, clip, run):
    scene, _ = clip
    out, summary = run
    assert summary['frames_fitted'] == FRAMES and summary['frames_skipped'] == 0
    assert summary['focal_source'] == 'given'
    fit_mpjpe = metrics.mpjpe(_kp3d(out), scene.kp3d).mean()
    results, _ = run_method(body_model, scene, 'reflect-seq', normal_prior_for(scene, 'vp'))
    bench_mpjpe = metrics.mpjpe(np.stack([r.keypoints for r in results]), scene.kp3d).mean()
    assert fit_mpjpe < 55.0  # (40.6 mm when written: this clip's given focal, no shape pass)
    assert abs(fit_mpjpe - bench_mpjpe) <= 0.05 * bench_mpjpe + 0.5
    for key in ('frames_total', 'frames_fitted', 'frames_skipped', 'skipped',
                'reproj_px_median_real', 'reproj_px_median_mirror', 'focal_px',
                'focal_source', 'mirror_normal', 'fps', 'per_frame'):
        assert key in summary
    assert set(summary['per_frame'][0]) >= {'frame', 'reproj_px_real', 'reproj_px_mirror',
                                            'quality'}
    assert metrics.normal_angle_deg(summary['mirror_normal'], scene.plane_normal) < 2.0


def test_no_smooth_keeps_the_passes_fits(body_model, clip, run, tmp_path):
    scene, annots = clip
    out, summary = run
    raw = fit_folder(annots, tmp_path, body_model, FitOptions(smooth=False), progress=False)
    assert all(p['smoothed'] for p in summary['per_frame'])
    assert not any(p['smoothed'] for p in raw['per_frame'])
    assert [p['pass'] for p in raw['per_frame']] == [p['pass'] for p in summary['per_frame']]
    smoothed, passes = (metrics.pa_mpjpe(_kp3d(d), scene.kp3d).mean() for d in (out, tmp_path))
    assert smoothed < passes, (smoothed, passes)


def test_smpl_files_load_back_and_reproject(body_model, clip, run):
    scene, _ = clip
    out, summary = run
    K = np.array(json.load(open(out / 'camera.json'))['K'])

    def rest_root(betas):
        with torch.no_grad():
            return body_model(betas=torch.as_tensor(betas, dtype=torch.float32)[None]) \
                .rest_root[0].numpy().astype(np.float64)
    errors = []
    for t in range(FRAMES):
        entries = json.load(open(out / 'smpl' / f'{t:06d}.json'))
        assert [e['id'] for e in entries] == [0, 1]
        p = params_from_easymocap(entries[0], rest_root)
        tens = {k: torch.as_tensor(getattr(p, k), dtype=torch.float32)[None]
                for k in ('betas', 'body_pose', 'global_orient', 'transl')}
        with torch.no_grad():
            kp = body_model(**tens).keypoints[0].numpy().astype(np.float64)
        uvw = kp @ K.T
        obs = scene.kp2d[t]
        vis = obs[:, 2] > 0
        errors.append(np.median(np.linalg.norm(uvw[vis, :2] / uvw[vis, 2:] - obs[vis, :2],
                                               axis=1)))
    assert abs(np.median(errors) - summary['reproj_px_median_real']) < 1.0


def _to_openpose(annots, dest):
    dest.mkdir()
    for path in sorted(annots.glob('*.json')):
        data = json.load(open(path))
        people = [{'pose_keypoints_2d': np.asarray(a['keypoints']).reshape(-1).tolist()}
                  for a in data['annots'][::-1]]  # order swapped, no ids
        json.dump({'version': 1.3, 'people': people}, open(dest / path.name, 'w'))


def test_openpose_layout_without_ids_gives_the_same_result(body_model, clip, run, tmp_path):
    scene, annots = clip
    out, summary = run
    _to_openpose(annots, tmp_path / 'openpose')
    s2 = fit_folder(tmp_path / 'openpose', tmp_path / 'run2', body_model,
                    FitOptions(focal=float(scene.K[0, 0]), image_size=scene.image_size),
                    progress=False)
    assert s2['frames_fitted'] == FRAMES
    assert all(r['source'] == 'geometry' for r in s2['roles'].values())
    assert np.abs(_kp3d(tmp_path / 'run2') - _kp3d(out)).max() < 0.01


def test_bad_input_is_skipped_counted_and_named(body_model, clip, tmp_path):
    scene, annots = clip
    bad = tmp_path / 'bad'
    bad.mkdir()
    for path in sorted(annots.glob('*.json'))[:6]:
        (bad / path.name).write_text(path.read_text())
    (bad / '000002.json').write_text('{"annots": [')                 # malformed
    data = json.load(open(bad / '000003.json'))
    data['annots'] = data['annots'][:1]                               # no reflection
    json.dump(data, open(bad / '000003.json', 'w'))
    data = json.load(open(bad / '000004.json'))
    data['width'] = 1280                                              # another image size
    json.dump(data, open(bad / '000004.json', 'w'))
    summary = fit_folder(bad, tmp_path / 'out', body_model, FitOptions(), progress=False)
    reasons = {s['frame']: s['reason'] for s in summary['skipped']}
    assert summary['frames_total'] == 6 and summary['frames_fitted'] == 3
    assert 'malformed JSON' in reasons['000002'] and '000002.json' in reasons['000002']
    assert 'pair' in reasons['000003'] and 'image size' in reasons['000004']


def test_cli_exit_code_nonzero_only_when_nothing_fitted(tmp_path):
    empty = tmp_path / 'junk'
    empty.mkdir()
    (empty / '000000.json').write_text('not json')
    proc = subprocess.run([sys.executable, '-m', 'mirror_pose_ros.cli', 'fit', str(empty),
                           '--out', str(tmp_path / 'o'), '--quiet', '--no-auto-focal'],
                          capture_output=True, text=True)
    assert proc.returncode == 1 and 'fitted 0 of 1' in proc.stdout


LONG_FRAMES = 90


@pytest.fixture(scope='module')
def long_clip(body_model, tmp_path_factory):
    """A clip long enough to interrupt part-way: the 12-frame clip's whole fit (~0.2 s
    since the compiled loops) ended before a signal sent at its 4th file landed."""
    scene = make_scene(body_model, np.random.default_rng(8), frames=LONG_FRAMES,
                       motion='squat')
    return scene, write_scene(scene, tmp_path_factory.mktemp('long_clip'))


def test_interrupt_and_resume_give_the_same_outputs(long_clip, tmp_path):
    scene, annots = long_clip
    out_ref, out = tmp_path / 'uninterrupted', tmp_path / 'resumed'
    cmd = [sys.executable, '-m', 'mirror_pose_ros.cli', 'fit', str(annots), '--quiet', '--out']
    subprocess.run(cmd + [str(out_ref)], check=True, capture_output=True, timeout=300)
    cmd = cmd + [str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and len(list(out.glob('smpl/*.json'))) < 4:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=60)
    # Interrupted part-way (exit 130), in the forward or the reverse pass: the checkpoint
    # holds fewer than the 2 x LONG_FRAMES fits of a whole run, and at least the 4 frames seen
    # but the last (the signal may land between a frame's files and its checkpoint: the
    # resumed run fits that frame again).
    assert proc.returncode == 130, 'the run should have been interrupted part-way'
    saved = checkpoints.load(out / '.checkpoint.pt')
    assert 3 <= len(saved['done']) + len(saved['done_back']) < 2 * LONG_FRAMES
    assert not list(out.rglob('*.tmp'))  # no half-written file
    subprocess.run(cmd + ['--resume'], check=True, capture_output=True, timeout=300)
    for sub in ('smpl', 'keypoints3d'):
        for path in sorted((out_ref / sub).glob('*.json')):
            assert json.load(open(out / sub / path.name)) == json.load(open(path)), path.name


def test_render_draws_both_bodies_on_their_keypoints(body_model, clip, run, tmp_path):
    scene, _ = clip
    out, _ = run
    count, missing = render_run(out, body_model, tmp_path / 'png')
    assert count == FRAMES and missing == 0
    img = cv2.imread(str(tmp_path / 'png' / '000005.png'))
    assert img.shape == (1080, 1920, 3)
    real_colour, mirror_colour = (60, 200, 60), (30, 140, 255)

    def hits(image, kp, colour):
        """Of four joints, how many have a pixel of the body colour's hue (shaded) near."""
        target = np.array(colour, float) / max(colour)
        idx = [kpfmt.BODY25.index(n) for n in ('neck', 'mid_hip', 'left_knee', 'right_knee')]
        count = 0
        for x, y in np.round(kp[idx]).astype(int):
            patch = image[max(y - 6, 0):y + 7, max(x - 6, 0):x + 7].astype(int)
            ratio = patch / np.maximum(patch.max(-1, keepdims=True), 1)
            count += bool((np.abs(ratio - target).max(-1) < 0.25).any())
        return count
    # The person is drawn last, over the reflection (which is behind them in this clip,
    # blended under them): the person's joints in the run's picture, the reflection's in
    # the same frame drawn alone by the same function.
    assert hits(img, scene.clean2d[5], real_colour) >= 3
    _, K, size, frames = load_run(out, body_model)
    name, _, real, mirror, plane = frames[5]
    assert name == '000005' and real is not None and mirror is not None
    alone = render_frame(body_model, K, size, None, mirror, plane)
    assert hits(alone, scene.mirror_clean2d[5], mirror_colour) >= 3
    assert hits(alone, scene.clean2d[5], real_colour) == 0  # (only the reflection drawn)
    background = img[5:60, 5:60]
    assert (background == 40).all()  # blank canvas away from the bodies
    render_run(out, body_model, tmp_path / 'skel', skeleton=True, side=True)
    assert (tmp_path / 'skel' / '000000.png').is_file()


def test_export_dataset_filters_by_quality(body_model, run, tmp_path):
    out, summary = run
    qualities = [p['quality'] for p in summary['per_frame']]
    threshold = float(np.median(qualities))
    report = export_dataset([out], tmp_path / 'ds.npz', body_model, min_quality=threshold)
    kept = sum(q >= threshold for q in qualities)
    assert report['frames_kept'] == kept and report['frames_dropped'] == FRAMES - kept
    data = np.load(tmp_path / 'ds.npz')
    assert data['keypoints3d'].shape == (kept, 25, 3) and data['K'].shape == (kept, 3, 3)
    assert data['joints3d'].shape == (kept, 24, 3) and (data['quality'] >= threshold).all()
    assert data['keypoints2d'].shape == (kept, 25, 3)


def test_resume_inside_the_reverse_pass_gives_the_same_outputs(body_model, clip, run,
                                                               tmp_path, monkeypatch):
    """Interrupted while both passes run in lockstep (the checkpoint holds the forward
    pass alone), resumed (the rest of the forward pass, then the reverse pass, one after
    the other), interrupted inside that reverse pass and resumed again: the uninterrupted
    run's files."""
    from mirror_pose_ros.fitting import fitter as fitter_mod
    _, annots = clip
    out_ref, summary_ref = run
    assert {p['pass'] for p in summary_ref['per_frame']} <= {'forward', 'backward'}
    real_end = fitter_mod.MirrorFitter.end_frame
    calls = {'n': 0, 'at': None}

    def interrupted(self, frame):
        calls['n'] += 1
        if calls['n'] == calls['at']:
            raise KeyboardInterrupt
        return real_end(self, frame)
    monkeypatch.setattr(fitter_mod.MirrorFitter, 'end_frame', interrupted)
    out = tmp_path / 'resumed'
    shape = min(15, FRAMES)
    calls['at'] = shape + 2 * 4 + 1  # the shape pass, 4 lockstep frames of both passes
    with pytest.raises(KeyboardInterrupt):  # (a checkpoint after every frame)
        fit_folder(annots, out, body_model, FitOptions(checkpoint_period_s=0), progress=False)
    saved = checkpoints.load(out / '.checkpoint.pt')
    assert saved['phase'] == 'forward' and len(saved['done']) == 4 and not saved['done_back']
    calls['n'], calls['at'] = 0, (FRAMES - 4) + 4  # the forward pass's rest, 3 reverse
    with pytest.raises(KeyboardInterrupt):
        fit_folder(annots, out, body_model, FitOptions(resume=True, checkpoint_period_s=0),
                   progress=False)
    saved = checkpoints.load(out / '.checkpoint.pt')
    assert saved['phase'] == 'backward' and len(saved['done_back']) == 3
    monkeypatch.setattr(fitter_mod.MirrorFitter, 'end_frame', real_end)
    summary = fit_folder(annots, out, body_model, FitOptions(resume=True), progress=False)
    assert summary['frames_fitted'] == FRAMES
    for sub in ('smpl', 'keypoints3d'):
        for path in sorted((out_ref / sub).glob('*.json')):
            assert json.load(open(out / sub / path.name)) == json.load(open(path)), path.name


def test_ctrl_c_inside_the_smoothing_stops_at_the_next_frame_and_resumes(
        body_model, clip, run, tmp_path, monkeypatch):
    """A Ctrl-C while the smoothing runs stops it at the end of the frame being refitted
    (not after all its sweeps); the checkpoint then holds the passes' fits, and a resumed
    run smooths them again: the uninterrupted run's files."""
    from mirror_pose_ros.fitting import smoother
    _, annots = clip
    out_ref, _ = run
    real_solve = smoother.Refit.solve
    calls = {'n': 0, 'signal': None}

    def solve(self, *args):
        calls['n'] += 1
        if calls['n'] == 5:  # inside the first sweep (12 frames, 4 sweeps)
            calls['signal'] = calls['n']
            os.kill(os.getpid(), signal.SIGINT)
        return real_solve(self, *args)
    monkeypatch.setattr(smoother.Refit, 'solve', solve)
    out = tmp_path / 'smoothing'
    with pytest.raises(KeyboardInterrupt):
        fit_folder(annots, out, body_model, FitOptions(checkpoint_period_s=1e6),
                   progress=False)
    assert calls['n'] == calls['signal']  # the frame refitted, then stopped
    saved = checkpoints.load(out / '.checkpoint.pt')
    assert saved['phase'] == 'backward' and len(saved['kept']) == FRAMES
    monkeypatch.setattr(smoother.Refit, 'solve', real_solve)
    summary = fit_folder(annots, out, body_model, FitOptions(resume=True), progress=False)
    assert summary['fps'] is None  # (no frame fitted again: the passes were done)
    assert summary['frames_fitted'] == FRAMES and all(p['smoothed']
                                                      for p in summary['per_frame'])
    for sub in ('smpl', 'keypoints3d'):
        for path in sorted((out_ref / sub).glob('*.json')):
            assert json.load(open(out / sub / path.name)) == json.load(open(path)), path.name


def test_checkpoints_are_throttled_and_a_crash_resumes_from_the_last(body_model, clip, run,
                                                                     tmp_path, monkeypatch):
    """With the default period the checkpoint (which holds every fit so far) is written
    after the first frame and then at most every 2 s, not after each of the 2 x 12 + shape
    pass frames; a crash on the last frame of the passes (in lockstep) resumes from the
    last checkpoint written and still gives the uninterrupted run's files."""
    from mirror_pose_ros.fitting import fitter as fitter_mod
    _, annots = clip
    out_ref, _ = run
    saves = []
    real_save = checkpoints.save
    monkeypatch.setattr(checkpoints, 'save', lambda path, obj: (saves.append(len(
        obj.get('done', []))), real_save(path, obj)))
    real_end = fitter_mod.MirrorFitter.end_frame
    calls = {'n': 0}

    def crash(self, frame):
        calls['n'] += 1
        if calls['n'] == min(15, FRAMES) + 2 * FRAMES:  # the reverse pass's last frame
            raise RuntimeError('crash')
        return real_end(self, frame)
    monkeypatch.setattr(fitter_mod.MirrorFitter, 'end_frame', crash)
    out = tmp_path / 'crashed'
    with pytest.raises(RuntimeError):
        fit_folder(annots, out, body_model, FitOptions(checkpoint_period_s=1e6),
                   progress=False)
    assert saves == [1]  # the first frame's only
    monkeypatch.setattr(fitter_mod.MirrorFitter, 'end_frame', real_end)
    monkeypatch.setattr(checkpoints, 'save', real_save)
    summary = fit_folder(annots, out, body_model, FitOptions(resume=True), progress=False)
    assert summary['frames_fitted'] == FRAMES
    for sub in ('smpl', 'keypoints3d'):
        for path in sorted((out_ref / sub).glob('*.json')):
            assert json.load(open(out / sub / path.name)) == json.load(open(path)), path.name


def test_checkpoint_write_interrupted_leaves_the_previous_one_whole(tmp_path, monkeypatch):
    path = tmp_path / '.checkpoint.pt'
    checkpoints.save(path, {'done': ['000000']})
    real_save = torch.save

    def interrupted(obj, f):
        open(f, 'wb').write(b'half')  # a partial write, then Ctrl-C
        raise KeyboardInterrupt
    monkeypatch.setattr(checkpoints.torch, 'save', interrupted)
    with pytest.raises(KeyboardInterrupt):
        checkpoints.save(path, {'done': ['000000', '000001']})
    monkeypatch.setattr(checkpoints.torch, 'save', real_save)
    assert not list(tmp_path.glob('*.tmp'))
    assert checkpoints.load(path) == {'done': ['000000']}


class _RunsCode:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        import os
        return os.system, (f'touch {self.path}',)


@pytest.mark.parametrize('content', ['crafted', 'truncated', 'garbage', 'foreign', 'keys'])
def test_resume_refuses_a_bad_checkpoint_in_one_line(clip, run, tmp_path, content):
    """A crafted checkpoint (torch.save of an object whose unpickling runs a command) is
    refused and runs nothing; corrupt or foreign ones are one line naming the file, exit 2
    (they were an UnpicklingError / EOFError / KeyError traceback)."""
    _, annots = clip
    out_ref, _ = run
    out = tmp_path / 'out'
    shutil.copytree(out_ref, out)
    ckpt, marker = out / '.checkpoint.pt', tmp_path / 'ran'
    if content == 'crafted':
        torch.save({'stream': _RunsCode(marker)}, ckpt)
    elif content == 'truncated':
        ckpt.write_bytes((out_ref / '.checkpoint.pt').read_bytes()[:100])
    elif content == 'garbage':
        ckpt.write_bytes(b'\x00' * 64)
    elif content == 'foreign':
        torch.save({'weights': torch.zeros(3)}, ckpt)
    else:
        checkpoints.save(ckpt, {'done': []})
    cmd = [sys.executable, '-m', 'mirror_pose_ros.cli', 'fit', str(annots), '--out', str(out),
           '--resume', '--quiet']
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and not marker.exists()
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in res.stderr, res.stderr
    assert str(ckpt) in lines[0] and 'without --resume' in lines[0]


def test_fit_skips_malformed_files_names_them_and_goes_on(clip, tmp_path):
    """Malformed files among good ones: each skipped with its file and field in the
    summary, the rest fitted (each once ended the run in a traceback)."""
    _, annots = clip
    folder = tmp_path / 'annots'
    shutil.copytree(annots, folder)
    names = sorted(p.name for p in folder.glob('*.json'))
    bad = {names[2]: '{"annots": 5}',
           names[5]: '{"width": null, "height": 1080, "annots": []}',
           names[7]: json.dumps({'annots': [{'personID': 0, 'keypoints': [['1', 2, 0.5]] * 25}]})}
    for name, text in bad.items():
        (folder / name).write_text(text)
    out = tmp_path / 'out'
    res = subprocess.run([sys.executable, '-m', 'mirror_pose_ros.cli', 'fit', str(folder),
                          '--out', str(out), '--quiet', '--forward-only'],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    summary = json.load(open(out / 'summary.json'))
    assert summary['frames_fitted'] == FRAMES - 3 and summary['frames_total'] == FRAMES
    reasons = {s['frame']: s['reason'] for s in summary['skipped']}
    assert set(reasons) == {Path(n).stem for n in bad}
    assert 'annots: expected a list' in reasons[Path(names[2]).stem]
    assert 'width: expected an integer' in reasons[Path(names[5]).stem]
    assert "keypoints: expected numbers, found str '1'" in reasons[Path(names[7]).stem]


def test_two_workers_give_the_files_of_one(body_model, tmp_path):
    """--workers 2 fits the reverse pass in a forked process while this one fits the forward
    pass: after the shape pass they share nothing but the beta, so every file is the one
    worker's, to the last digit. (A clip on which both passes win frames: seed 5's squat,
    7 of 12 from the reverse pass with the tests' one BLAS / OpenMP thread.)"""
    scene = make_scene(body_model, np.random.default_rng(5), frames=FRAMES, motion='squat')
    annots = write_scene(scene, tmp_path / 'clip')
    out_ref = tmp_path / 'one'
    summary_ref = fit_folder(annots, out_ref, body_model, FitOptions(), progress=False)
    out = tmp_path / 'two'
    summary = fit_folder(annots, out, body_model, FitOptions(workers=2), progress=False)
    assert summary['frames_fitted'] == summary_ref['frames_fitted'] == FRAMES
    assert [p['pass'] for p in summary['per_frame']] == \
        [p['pass'] for p in summary_ref['per_frame']]
    assert {p['pass'] for p in summary['per_frame']} == {'forward', 'backward'}
    for sub in ('smpl', 'keypoints3d'):
        for path in sorted((out_ref / sub).glob('*.json')):
            assert json.load(open(out / sub / path.name)) == json.load(open(path)), path.name


_FORK_AFTER_THREADS = """
import numpy as np, torch
from mirror_pose_ros.body.io import load_body_model
from mirror_pose_ros.fitting.fitter import MirrorFitter, observations_from_scene
from mirror_pose_ros.synth.scene import make_scene
from mirror_pose_ros.types import Camera
torch.set_num_threads(2)
torch.randn(512, 512) @ torch.randn(512, 512)  # (the parent's OpenMP pool now runs)
model = load_body_model()
scene = make_scene(model, np.random.default_rng(5), frames=8, motion='squat')
f = MirrorFitter(model, Camera(scene.K), 'reflect', normal_prior=scene.plane_normal)
obs = observations_from_scene(scene)
two = f.fit_sequence(obs, workers=2)
one = f.fit_sequence(obs, workers=1)
print(' '.join(r.extras['pass'] for r in two))
print(' '.join(r.extras['pass'] for r in one))
print(max(float(np.abs(a.joints - b.joints).max()) for a, b in zip(two, one)))
"""


def test_the_reverse_worker_runs_after_the_parent_used_torch_threads():
    """fit_sequence(workers=2) from a Python caller whose torch ran with two threads: the
    forked reverse pass used to wait forever in its first parallel region (the child
    inherits an OpenMP pool without its threads); it now takes one thread and finishes."""
    env = dict(os.environ, OMP_NUM_THREADS='2')
    proc = subprocess.Popen([sys.executable, '-c', _FORK_AFTER_THREADS], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # (its worker too, on a timeout)
    try:
        stdout, stderr = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail('fit_sequence(workers=2) did not finish in 120 s')
    assert proc.returncode == 0, stderr[-2000:]
    passes_two, passes_one, gap = stdout.strip().splitlines()[-3:]
    # the worker's reverse pass is the one-worker run's: the same frames kept, the same bodies
    assert passes_two == passes_one and len(passes_two.split()) == 8
    assert float(gap) < 1e-6


def test_several_people_each_pair_fitted_under_its_own_ids(body_model, tmp_path):
    """A crowd's detections paired and slotted as `mirror-pose detect` writes them (pair k:
    personIDs 2k and 2k + 1), then `fit`: each pair fitted as its own sequence, the files
    holding one id per person and per reflection, each id following one person; the pairs
    fitted at one scale for the scene (fitting.scene.scene_statures): the mid hips within 100 mm
    after one scale for the clip (49 mm when written; each pair at its own scale: 207)."""
    from mirror_pose_ros.detect.pairing import RoleTracker
    from mirror_pose_ros.detect.run import PairSlots
    from mirror_pose_ros.io.annotations import write_easymocap_frame
    from mirror_pose_ros.synth.crowd import make_crowd
    # (unoccluded: the scene as written, before synth/occlusion.py)
    crowd = make_crowd(body_model, np.random.default_rng(2), people=3, frames=24,
                       noise=NoiseConfig(hidden_drop=0.0))
    tracker, slots = RoleTracker(), PairSlots()
    annots = tmp_path / 'annots'
    truth = {}
    for t, dets in enumerate(crowd.frames):
        people = []
        for slot, pair in slots.assign(tracker.update(dets)):
            people += [(2 * slot, dets[pair.real]), (2 * slot + 1, pair.mirror_kp)]
            truth.setdefault(slot, []).append((t, crowd.truth[t][pair.real][0]))
        write_easymocap_frame(annots / f'{t:06d}.json', f'{t:06d}', crowd.scene.image_size,
                              people, K=crowd.scene.K)
    assert len(truth) == 3
    out = tmp_path / 'run'
    summary = fit_folder(annots, out, body_model, FitOptions(K=crowd.scene.K),
                         progress=False)
    assert set(summary['bodies']) == {'0', '1', '2'}
    hips = []  # (fitted, true) mid hips of every pair
    for slot, seen in truth.items():
        person = np.bincount([k for _, k in seen]).argmax()
        assert sum(k == person for _, k in seen) >= 0.95 * len(seen)  # one person a slot
        pred, gt = [], []
        for t, _ in seen:
            entries = {e['id']: e for e in json.load(open(out / 'keypoints3d' / f'{t:06d}.json'))}
            assert 2 * slot in entries and 2 * slot + 1 in entries
            pred.append(np.array(entries[2 * slot]['keypoints3d'])[:, :3])
            gt.append(crowd.kp3d[person, t])
        assert metrics.pa_mpjpe(np.stack(pred), np.stack(gt)).mean() < 40.0
        hips += [(p[8], g[8]) for p, g in zip(pred, gt)]
    p, g = (np.array(v) for v in zip(*hips))
    scale = (p * g).sum() / (p * p).sum()
    assert 1000 * np.linalg.norm(scale * p - g, axis=1).mean() < 100.0
    smpl = json.load(open(out / 'smpl' / '000012.json'))
    assert sorted(e['id'] for e in smpl) == [0, 1, 2, 3, 4, 5]


def test_confidences_as_annotators_write_them_are_fitted_and_counted(body_model, clip,
                                                                      tmp_path):
    """Three files with confidences of 1.06 and -1 (not labelled) among good ones: every
    frame fitted, the repairs counted in summary.json (these files were once skipped)."""
    _, annots = clip
    src = tmp_path / 'annots'
    shutil.copytree(annots, src)
    for path in sorted(src.glob('*.json'))[:3]:
        data = json.loads(path.read_text())
        data['annots'][0]['keypoints'][11][2] = 1.06
        data['annots'][1]['keypoints'][4][2] = -1
        path.write_text(json.dumps(data))
    summary = fit_folder(src, tmp_path / 'out', body_model, FitOptions(), progress=False)
    assert summary['frames_fitted'] == FRAMES and summary['frames_skipped'] == 0
    repairs = summary['input_repairs']
    assert repairs['confidence > 1']['values'] == 3 and repairs['confidence < 0']['values'] == 3
    assert repairs['confidence > 1']['first'].startswith('confidence 1.0600 at joint 11 in ')
    on_disk = json.loads((tmp_path / 'out' / 'summary.json').read_text())
    assert on_disk['input_repairs'] == repairs


def _crowd_folder(crowd, folder, layout, rng):
    """The crowd's detections as a detector writes them: shuffled, no ids; OpenPose
    (``*_keypoints.json``, no image size) or EasyMocap layout."""
    folder.mkdir()
    for t, dets in enumerate(crowd.frames):
        order = rng.permutation(len(dets))
        if layout == 'openpose':
            people = [{'person_id': [-1], 'pose_keypoints_2d': dets[i].reshape(-1).tolist()}
                      for i in order]
            (folder / f'{t:06d}_keypoints.json').write_text(json.dumps({'people': people}))
        else:
            annots = [{'keypoints': dets[i].tolist()} for i in order]
            w, h = crowd.scene.image_size
            (folder / f'{t:06d}.json').write_text(json.dumps(
                {'filename': f'{t:06d}.jpg', 'width': w, 'height': h, 'annots': annots}))


@pytest.mark.parametrize('layout', ['openpose', 'easymocap'])
def test_an_id_less_crowd_folder_fits_every_pair_under_ids_that_follow_one_person(
        body_model, tmp_path, layout):
    """Three people and their reflections per frame, shuffled and without ids (as OpenPose
    or any detector writes them): every pair is found and fitted under ids of its own
    (2k, 2k + 1), each id following one person; each fitted body, projected, sits on its
    person's own keypoints (the match by projection: no id of the truth is used)."""
    from mirror_pose_ros.synth.crowd import make_crowd
    crowd = make_crowd(body_model, np.random.default_rng(4), people=3, frames=24,
                       noise=NoiseConfig(hidden_drop=0.0))
    _crowd_folder(crowd, tmp_path / 'annots', layout, np.random.default_rng(0))
    out = tmp_path / 'run'
    summary = fit_folder(tmp_path / 'annots', out, body_model,
                         FitOptions(K=crowd.scene.K), progress=False)
    assert set(summary['bodies']) == {'0', '1', '2'}, summary.get('bodies')
    assert summary['crowd_pairing']['pairs'] >= 0.99 * 3 * 24
    assert len(summary['scene_statures_m']) == 3
    K, T = crowd.scene.K, len(crowd.frames)
    stem = '{:06d}_keypoints' if layout == 'openpose' else '{:06d}'  # (output names: inputs')
    truth2d = project(crowd.kp3d, K)  # (P, T, 25, 2)
    height = np.ptp(truth2d[..., 1], axis=-1)  # (P, T) px
    matched, pred, gt = {}, {}, {}  # id -> [(t, person)]
    for t in range(T):
        for e in json.load(open(out / 'keypoints3d' / f'{stem.format(t)}.json')):
            if e['id'] % 2:
                continue  # (the reflections' bodies)
            kp = np.array(e['keypoints3d'])[:, :3]
            err = np.linalg.norm(project(kp, K)[None] - truth2d[:, t], axis=-1).mean(-1)
            k = int(err.argmin())
            if err[k] < 0.1 * height[k, t]:
                matched.setdefault(e['id'], []).append((t, k))
                pred.setdefault(e['id'], []).append(kp)
                gt.setdefault(e['id'], []).append(crowd.kp3d[k, t])
    found = {(t, k) for seen in matched.values() for t, k in seen}
    assert len(found) >= 0.99 * 3 * T, len(found)  # person-frames found
    switches = sum(int(np.sum(np.diff([k for _, k in seen]) != 0)) for seen in matched.values())
    assert switches <= 1, matched
    for pid in pred:
        assert metrics.pa_mpjpe(np.stack(pred[pid]), np.stack(gt[pid])).mean() < 40.0, pid


def project(points, K):
    """Pixels (..., 2) of camera-frame points (..., 3)."""
    uvw = points @ K.T
    return uvw[..., :2] / uvw[..., 2:3]


def test_render_over_a_video_keeps_each_body_on_its_own_frame_at_the_source_rate(
        body_model, run, tmp_path):
    """Frames 3 and 4 not fitted: the output still has every video frame, in order (the
    background's grey level is its frame number), those two without a body, at the
    source's 25 fps (it used to read one video frame per fitted frame, at 30 fps)."""
    out, _ = run
    src = tmp_path / 'run'
    shutil.copytree(out, src)
    for name in ('000003', '000004'):
        (src / 'smpl' / f'{name}.json').unlink()
    w, h = json.loads((src / 'camera.json').read_text())['image_size']
    small = (w // 4, h // 4)
    video = tmp_path / 'clip.mp4'
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*'mp4v'), 25.0, small)
    for i in range(FRAMES):
        writer.write(np.full((small[1], small[0], 3), 20 + 15 * i, np.uint8))
    writer.release()
    count, missing = render_run(src, body_model, tmp_path / 'out.mp4', video=video)
    assert (count, missing) == (FRAMES, 0)
    cap = cv2.VideoCapture(str(tmp_path / 'out.mp4'))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(25.0)
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img.astype(float))
    assert len(frames) == FRAMES
    levels = 20 + 15 * np.arange(FRAMES)
    for i, img in enumerate(frames):  # its own video frame: the nearest grey level
        assert np.abs(levels - np.median(img[:8, :8])).argmin() == i, i
    # what was drawn over it: a body (the mesh covers a few % of the image), or none
    drawn = [float((np.abs(img - np.median(img)).max(-1) > 30).mean()) for img in frames]
    assert all((d < 0.002) == (i in (3, 4)) for i, d in enumerate(drawn)), drawn
    # a span of frame numbers: those frames only, still each over its own
    count, _ = render_run(src, body_model, tmp_path / 'span.mp4', video=video, span=(2, 6))
    cap = cv2.VideoCapture(str(tmp_path / 'span.mp4'))
    got = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        got.append(int(np.abs(levels - np.median(img[:8, :8])).argmin()))
    assert count == 4 and got == [2, 3, 4, 5]

"""``mirror-pose demo``: the live pipeline end to end on a synthetic gym-mirror clip.

Writes a clip with ground truth (or takes ``--annots``), starts the nodes as separate
processes over DDS on loopback (recorder, fitting, calibration, ingestion at 30 fps),
watches the outputs, stops everything, reads the MCAP back and prints accuracy against
ground truth, output rate, latency and the MCAP path.
"""

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from mirror_pose_ros.ros.demo_report import format_report, mcap_counts  # noqa: F401
from mirror_pose_ros.ros.env import apply_ros_safety
from mirror_pose_ros.ros.processes import start_node, stop_nodes

NODES = ('mcap_recorder', 'pose_fitting', 'mirror_calibration', 'keypoint_ingestion')


def _edges_from_annotation(annots, out):
    """The first frame's vanish_line as an edges file (None when there is none)."""
    first = sorted(Path(annots).glob('*.json'))[0]
    lines = json.load(open(first)).get('vanish_line')
    if not lines:
        return None
    with open(out, 'w') as fh:
        json.dump(lines, fh)
    return out


def _clip(out, annots, seed, frames, log):
    """The clip to stream: ``annots`` or a synthetic one written to ``out/clip``.
    Returns (annots folder, files, image size, scene or None, gt or None)."""
    from mirror_pose_ros.io.annotations import read_frame

    gt = scene = None
    if annots is None:
        from mirror_pose_ros.body.io import load_body_model
        from mirror_pose_ros.synth.scene import make_scene
        from mirror_pose_ros.synth.write import write_scene
        scene = make_scene(load_body_model(), np.random.default_rng(seed), frames=frames)
        annots = write_scene(scene, out / 'clip')
        gt = np.load(out / 'clip' / 'gt.npz')
        log(f'demo: synthetic {scene.motion} clip, {frames} frames, stature '
            f'{scene.stature:.2f} m, focal {scene.K[0, 0]:.0f} px -> {annots}')
    annots = Path(annots)
    files = sorted(annots.glob('*.json'))
    size = read_frame(files[0]).image_size or (1920, 1080)
    return annots, files, size, scene, gt


def _render(scene, out, rate, log):
    """The synthetic clip rendered to pixels: ``out/clip.mp4``."""
    from mirror_pose_ros.body.io import load_body_model
    from mirror_pose_ros.synth.render import render_scene, write_video
    path = out / 'clip.mp4'
    t0 = time.perf_counter()
    n = write_video(path, (img for _, img in render_scene(load_body_model(), scene)), rate,
                    scene.image_size)
    log(f'demo: rendered {n} frames (body model and reflection) to {path} in '
        f'{time.perf_counter() - t0:.0f} s')
    return path


def _first_frame(video, out):
    import cv2

    from mirror_pose_ros.detect.source import FrameSource
    _, _, rgb = next(iter(FrameSource(video)))
    path = out / 'scene.png'
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return path


def run_demo(out_dir=None, annots=None, seed=0, frames=300, rate=30.0, log=print,
             queue_depth=30, skip_stale=True, offline=True, refit=True, pixels=False,
             smooth_lag=0):
    """Run the demo; returns the report dict. ``queue_depth``: observations the fitting node
    queues; ``skip_stale``: it skips those 1.5 frame intervals late (live catch-up after a
    slow fit; False fits every queued frame, as replays do). ``offline``: on a synthetic
    clip, also fit it as the bench's reflect-seq row does (offline: shape pass, both
    directions) for the comparable figures (``offline_*`` keys); ``refit``: also refit the
    recorded capture the way ``mirror-pose fit capture.mcap`` does (``refit_*`` keys: the
    offline sequence fit of what the live stream saw, its calibration included).
    ``pixels``: the synthetic clip rendered to video and streamed as a camera would
    (video_publisher, JPEG) through keypoint_detector instead of as keypoints
    (``detector`` key: its frames in/out, dropped, ms). ``smooth_lag``: the fitting
    node's (1: fits a frame late, refitted between both neighbours)."""
    import rclpy

    from mirror_pose_ros.ros.demo_probe import matched_readers, OutputProbe
    from mirror_pose_ros.ros.demo_report import offline_reference, refit_capture

    apply_ros_safety()
    out = Path(out_dir or tempfile.mkdtemp(prefix='mirror_pose_demo_'))
    out.mkdir(parents=True, exist_ok=True)
    annots, files, size, scene, gt = _clip(out, annots, seed, frames, log)
    if pixels and scene is None:
        raise ValueError('the pixel demo renders its synthetic clip: no --annots with it')
    video = _render(scene, out, rate, log) if pixels else None
    # The synthetic clip's mirror edges (its annotations' vanish_line) are not in the pixels.
    edges = None if pixels else _edges_from_annotation(annots, out / 'edges.json')
    mcap_path = out / 'capture.mcap'
    params = {
        'mcap_recorder': {'output': str(mcap_path)},
        'pose_fitting': {'queue_depth': queue_depth, 'skip_stale': skip_stale,
                         'smooth_lag': int(smooth_lag)},
        'mirror_calibration': {'image_width': size[0], 'image_height': size[1],
                               **({'edges_file': str(edges)} if edges else {})},
        'keypoint_ingestion': {'source': 'folder', 'folder': str(annots), 'rate': rate,
                               'wait_for_subscribers': 3},  # recorder, calibration, fitting
    }
    if pixels:
        params['keypoint_ingestion'] = {}
        params['keypoint_detector'] = {}
        params['video_publisher'] = {'source': str(video), 'rate': rate, 'compressed': True,
                                     'wait_for_subscribers': 1}
        # One frame of the camera, for the scene's lines (the focal), as a user would give.
        params['mirror_calibration']['scene_image'] = str(_first_frame(video, out))
    procs, logs = {}, {}
    rclpy.init()
    node = rclpy.create_node('mirror_pose_demo')
    probe = OutputProbe(node, log)

    def start(name):
        logs[name] = open(out / f'{name}.log', 'w')
        procs[name] = start_node(name, params[name], logs[name])

    def spin_until(done, timeout):
        deadline = time.time() + timeout
        while time.time() < deadline and not done():
            rclpy.spin_once(node, timeout_sec=0.05)
    try:
        for name in NODES[:3]:
            start(name)
        spin_until(lambda: node.count_subscribers('observation') >= 3 and
                   node.count_subscribers('fit/smpl') >= 1 and
                   node.count_publishers('fit/joints3d') >= 1, 60)  # all three ready
        if pixels:
            start('keypoint_ingestion')
            start('keypoint_detector')
            # Ready once the writers have matched their readers (diagnostics say so): a
            # reader on the graph may not be matched yet, and what it misses is lost.
            spin_until(lambda: matched_readers(probe.nodes, 'keypoint_detector') >= 1 and
                       matched_readers(probe.nodes) >= 3, 120)
            first = time.time() + 1.0
            params['video_publisher']['first_stamp'] = first
            start('video_publisher')
            log(f'demo: streaming {len(files)} rendered frames at {rate:.0f} fps through '
                'detector -> ingestion -> calibration -> fitting')
        else:
            start('keypoint_ingestion')  # it waits for its 3 subscribers itself
            log(f'demo: streaming {len(files)} frames at {rate:.0f} fps through ingestion '
                '-> calibration -> fitting')
        spin_until(lambda: len(probe.received) >= len(files) or (
            probe.t_last_out is not None and time.time() - probe.t_last_out > 10),
            len(files) / rate + 30)
        spin_until(lambda: False, 1.0)  # let the recorder take the last messages too
    finally:
        # recorder first: everything received is written
        stop_nodes(procs, logs, NODES + ('keypoint_detector', 'video_publisher'))
        node.destroy_node()
        rclpy.try_shutdown()
    frame_of = (lambda t: int(round((t - first) * rate))) if pixels else None
    report = probe.report(len(files), mcap_path, scene, gt, frame_of)
    if pixels:
        report['detector'] = probe.nodes.get('keypoint_detector', {})
    if offline and scene is not None:
        log('demo: the same clip offline, as the bench\'s reflect-seq row fits it')
        report.update(offline_reference(scene))
    if refit and not pixels and gt is not None and \
            report['mcap_messages'].get('/observation'):
        log('demo: refitting the capture offline (mirror-pose fit capture.mcap)')
        report.update(refit_capture(mcap_path, out / 'refit', gt))
    return report


__all__ = ['run_demo', 'format_report', 'mcap_counts']

"""pipeline: ingestion, calibration, fitting (and optionally the recorder) composed in one
process with a multi-threaded executor. (One process shares one GIL: its latency is ~3x
that of the nodes as separate processes, `mirror-pose demo`'s layout, which live use
should prefer.)"""

import argparse
import sys

from rclpy.parameter import Parameter


def build_nodes(folder=None, focal=0.0, record=None, rate=30.0, image_size=(1920, 1080)):
    """The nodes of the composed pipeline (and a recorder when ``record``)."""
    from mirror_pose_ros.ros.keypoint_ingestion import KeypointIngestion
    from mirror_pose_ros.ros.mcap_recorder import McapRecorder
    from mirror_pose_ros.ros.mirror_calibration import MirrorCalibration
    from mirror_pose_ros.ros.pose_fitting import PoseFitting

    def params(**kw):
        return [Parameter(k, value=v) for k, v in kw.items()]
    nodes = []
    if record:
        nodes.append(McapRecorder(parameter_overrides=params(output=record)))
    nodes.append(PoseFitting())
    nodes.append(MirrorCalibration(parameter_overrides=params(
        focal=float(focal), image_width=image_size[0], image_height=image_size[1])))
    # A folder streams once fitting, calibration (and the recorder, which subscribes when it
    # sees the topic on the graph) listen: its first frames were lost to the recorder once.
    nodes.append(KeypointIngestion(parameter_overrides=params(
        source='folder' if folder else 'topic', folder=folder or '', rate=float(rate),
        wait_for_subscribers=3 if record else 2)))
    return nodes


def build_parser(prog='pipeline'):
    """The composed pipeline's flags (``mirror-pose pipeline --help``)."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split('\n')[0])
    parser.add_argument('--folder', help='annotation folder to stream (default: subscribe to '
                        'the keypoints topic)')
    parser.add_argument('--keep-running', action='store_true',
                        help='with --folder: keep running once the folder was played '
                        '(default: stop when its fits are out, with a summary)')
    parser.add_argument('--focal', type=float, default=0.0,
                        help='known focal length (px); 0: from the mirror edges or assumed '
                        '(default: %(default)s)')
    parser.add_argument('--rate', type=float, default=30.0,
                        help='frames/s from a folder (default: %(default)s)')
    parser.add_argument('--record', metavar='MCAP', help='also record to this MCAP file')
    parser.add_argument('--image-size', type=int, nargs=2, default=(1920, 1080),
                        metavar=('W', 'H'), help='image size of the keypoints (px; default: '
                        '%(default)s)')
    return parser


def main(args=None, prog='pipeline'):
    """``mirror-pose pipeline``: the nodes in one process until Ctrl-C, or with ``--folder``
    until the folder has been played and its fits are out (a summary line then)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    from mirror_pose_ros.ros import common
    from mirror_pose_ros.ros.env import apply_node_defaults

    parser = build_parser(prog)
    argv = sys.argv[1:] if args is None else args
    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    opts = parser.parse_args([a for a in argv if a not in ros_args])
    apply_node_defaults()
    rclpy.init(args=ros_args or None)
    nodes = []
    try:
        nodes = build_nodes(opts.folder, opts.focal, opts.record, opts.rate,
                            tuple(opts.image_size))
        common.freeze_startup_heap()
        # One process, several threads, one GIL: with the default 5 ms switch interval the
        # fitting thread, which drops the GIL in every torch call, waited up to 5 ms for it
        # each time, and a 13 ms fit took 2-3 s. A 0.2 ms interval: 13.9 ms (median).
        sys.setswitchinterval(2e-4)
        executor = MultiThreadedExecutor(num_threads=4)
        for n in nodes:
            executor.add_node(n)
        if opts.folder and not opts.keep_running:
            _play_folder(executor, nodes, opts)
        else:
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in nodes:
            if hasattr(n, 'close'):
                n.close()
            n.destroy_node()
        rclpy.try_shutdown()
    return 0


def spin_until_drained(executor, fitting, finished, tick=None, idle_s=2.0):
    """Spin until ``finished()`` (the source played its last frame) and no fit has come
    from ``fitting`` (the PoseFitting node) for ``idle_s``: its queue drained.
    ``tick(now)``: called every turn (a status line). With ``finished`` never true: until
    Ctrl-C."""
    import time
    finished_at = None
    while True:
        executor.spin_once(timeout_sec=0.05)
        now = time.monotonic()
        if tick is not None:
            tick(now)
        if finished_at is None and finished():
            finished_at = now
        if finished_at is not None and \
                now - max(finished_at, fitting.last_fit_s or 0.0) > idle_s:
            return


def _play_folder(executor, nodes, opts):
    """Play the folder until its fits are out, then print what was done."""
    ingestion, fitting = nodes[-1], next(n for n in nodes if hasattr(n, 'frames_fitted'))
    spin_until_drained(executor, fitting, lambda: ingestion.finished)
    print(f'pipeline: {ingestion.published} observations published from {opts.folder}, '
          f'{fitting.frames_fitted} fitted'
          + (f'; recorded to {opts.record}' if opts.record else ''), flush=True)


if __name__ == '__main__':
    sys.exit(main())

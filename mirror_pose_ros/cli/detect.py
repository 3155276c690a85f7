"""`mirror-pose detect`: a video or image folder -> annotation JSONs, person and reflection."""

import sys

NAME = 'detect'
PARSER = dict(help='detect the person and the reflection in a video or image folder',
              description='Run the pose detector on every frame of a video (or folder of '
                          'images), pair each person with their reflection over time (no '
                          'IDs needed) and write EasyMocap-layout annotation JSONs to '
                          'OUT/annots/ (personID 0 the person, 1 the reflection, 100+ '
                          'anyone else), with OUT/detect_summary.json. Then: mirror-pose '
                          'fit OUT --out FIT (or mirror-pose fit VIDEO, which does both).')


def add_detector_args(p):
    """--backend, --onnx-model, --max-people, --threads: which detector, how."""
    p.add_argument('--backend', choices=['blazepose', 'onnx'], default='blazepose',
                   help='blazepose (default: shipped weights, several people tracked) or '
                        'onnx (your YOLO-pose / RTMO model, --onnx-model)')
    p.add_argument('--onnx-model', metavar='PATH', default=None,
                   help='ONNX pose model for --backend onnx (COCO-17 or COCO-WholeBody)')
    p.add_argument('--max-people', type=int, default=2,
                   help='people to track (the person and the reflection: 2)')
    p.add_argument('--detector-threads', type=int, default=2,
                   help='threads of the detector runtime (default 2)')


def add_arguments(p):
    """The subcommand's flags."""
    p.add_argument('input', help='video file (.mp4, .mov, ...) or folder of images')
    p.add_argument('--out', required=True, help='output folder (annots/ inside)')
    add_detector_args(p)
    p.add_argument('--fps', type=float, default=None,
                   help='frame rate of an image folder (default 30; videos: their own)')
    p.add_argument('--limit', type=int, default=None, help='only the first N frames')
    p.add_argument('--quiet', action='store_true', help='no progress bar')


def detect_to_folder(args, out):
    """Detection of ``args.input`` into ``out``; returns the summary (raises InputError,
    RuntimeError, FileNotFoundError, ValueError with one line)."""
    from mirror_pose_ros.detect import make_detector
    from mirror_pose_ros.detect.run import detect_clip
    from mirror_pose_ros.detect.source import FrameSource

    source = FrameSource(args.input, args.fps)  # bad input fails before the model loads
    detector = make_detector(args.backend, args.onnx_model, args.max_people,
                             args.detector_threads)
    return detect_clip(source, out, detector, progress=not args.quiet, limit=args.limit)


def run(args):
    """Run the subcommand; returns its exit code."""
    from mirror_pose_ros.detect.run import format_summary

    try:
        summary = detect_to_folder(args, args.out)
    except (RuntimeError, FileNotFoundError, ValueError) as exc:
        print(f'mirror-pose detect: error: {exc}', file=sys.stderr)
        return 2
    print(f'{args.input}: {format_summary(summary)}; wrote {args.out}/annots')
    return 0 if summary['frames_paired'] else 1

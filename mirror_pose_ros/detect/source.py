"""Frames from a video file or an image folder, as (index, name, RGB image).

``open_source(path)`` -> :class:`FrameSource` with ``fps`` (the video's; 30 for folders
unless given), ``size`` (W, H) and ``count`` (frames, as the container says; folders exact).
Bad input fails at once with one line (:class:`~mirror_pose_ros.validation.InputError`):
a missing path, a file no decoder opens, a folder without images.
"""

import os
from pathlib import Path

import cv2

from mirror_pose_ros.validation import InputError

# FFmpeg's own lines ('moov atom not found') before the project's one-line error: quiet
# (read when a capture opens; a user's own setting is kept).
os.environ.setdefault('OPENCV_FFMPEG_LOGLEVEL', '-8')

IMAGE_SUFFIXES = ('.jpg', '.jpeg', '.png', '.bmp', '.tif', '.tiff', '.webp')
VIDEO_SUFFIXES = ('.mp4', '.mov', '.avi', '.mkv', '.webm', '.m4v', '.mpg', '.mpeg')


def is_video(path):
    """True for a file with a video suffix."""
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


def image_files(folder):
    """The image files of a folder, sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def is_image_folder(path):
    """A folder with images and no annotation JSONs."""
    p = Path(path)
    return p.is_dir() and not any(p.glob('*.json')) and not (p / 'annots').is_dir() and \
        bool(image_files(p))


class FrameSource:
    """Iterate (index, name, rgb (H, W, 3) uint8) over a video or an image folder."""

    def __init__(self, path, fps=None):
        self.path = Path(path)
        if not self.path.exists():
            raise InputError(str(path), 'no such file or folder')
        if self.path.is_dir():
            self.files = image_files(self.path)
            if not self.files:
                raise InputError(str(path), f'no images ({", ".join(IMAGE_SUFFIXES)}) in '
                                 'the folder')
            first = self._read(self.files[0])
            self.size = (first.shape[1], first.shape[0])
            self.fps, self.count = float(fps or 30.0), len(self.files)
        else:
            self.files = None
            cap = cv2.VideoCapture(str(self.path))
            ok, frame = cap.read() if cap.isOpened() else (False, None)
            if not ok or frame is None:
                cap.release()
                raise InputError(str(path), 'not a readable video (no decoder opens it, or '
                                 'it has no frames)')
            self.size = (frame.shape[1], frame.shape[0])
            self.fps = float(fps or cap.get(cv2.CAP_PROP_FPS) or 30.0)
            self.count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
            cap.release()

    @staticmethod
    def _read(path):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(str(path), 'not a readable image')
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def __iter__(self):
        if self.files is not None:
            for i, f in enumerate(self.files):
                yield i, f.stem, self._read(f)
            return
        cap = cv2.VideoCapture(str(self.path))
        try:
            i = 0
            while True:
                ok, frame = cap.read()
                if not ok:
                    break
                yield i, f'{i:06d}', cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                i += 1
        finally:
            cap.release()

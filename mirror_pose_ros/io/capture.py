"""Recorded live captures (MCAP, as ``mcap_recorder`` writes them) -> annotation folders.

A live stream fits causally: the body's stature is learned from the first frames and every
frame is published as it comes. A capture of that stream holds every paired observation and
the calibration's camera; refitting it offline (``mirror-pose fit capture.mcap``) runs the
sequence fit (shape from the clip first, both directions), the pseudo ground truth the
method is for. ROS-free: messages are decoded with ``mcap-ros2-support``.

The observation topic carries geometry_msgs/PolygonStamped with two BODY_25 blocks (the real
person, then the reflection in detector labels: msg_docs/observation.md); they are written
as EasyMocap-layout JSONs with personID 0 and 1, the camera's K and image size in every file
(so the fit takes the intrinsics as known and derives the normal from vanishing points).
A stream of several people (msg_docs/observation.md: tracked entries) is written as
``mirror-pose detect`` writes one: each tracked pair as 2k and 2k + 1, a track in its slot
k while it is in the stream (the first as 0 and 1), so ``mirror-pose fit`` refits every
body, at the scene's one scale.
"""

from pathlib import Path

import numpy as np

from mirror_pose_ros.io import observations as obs_layout
from mirror_pose_ros.io.annotations import PairSlots, write_easymocap_frame
from mirror_pose_ros.validation import Repairs

BODY25 = 25


def _stamp(header):
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _decoded_messages(path, topics):
    """[(topic, message)] of ``topics`` in a capture, and whether the file was cut short.

    A file closed normally is read through its index. One that was not (the recorder was
    killed, the power went: no summary, maybe a half-written last chunk) is read from the
    start record by record, as a non-seeking reader does, up to its last complete record.
    """
    import struct

    from mcap.exceptions import McapError
    from mcap.reader import make_reader, NonSeekingReader
    from mcap_ros2.decoder import DecoderFactory

    decoders = [DecoderFactory()]
    try:
        with open(path, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=decoders)
            return [(ch.topic, msg) for _, ch, _, msg in
                    reader.iter_decoded_messages(topics=topics)], False
    except (McapError, struct.error, EOFError):
        pass
    out = []
    try:
        with open(path, 'rb') as fh:
            reader = NonSeekingReader(fh, decoder_factories=decoders)
            messages = reader.iter_decoded_messages(topics=topics, log_time_order=False)
            for _, ch, _, msg in messages:
                out.append((ch.topic, msg))
    except (McapError, struct.error, EOFError) as exc:
        if not out and not _starts_like_mcap(path):
            raise ValueError(f'{path}: not a readable MCAP file ({exc or type(exc).__name__})'
                             ) from exc
        return out, True
    return out, False


def _starts_like_mcap(path):
    with open(path, 'rb') as fh:
        return fh.read(8) == b'\x89MCAP0\r\n'


def read_capture(path, topic: str = '/observation',
                 camera_topic: str = '/camera_info') -> dict:
    """The paired observations and the last camera of a capture.

    Returns a dict: ``stamps`` (N,) s, ``real`` and ``mirror`` (N, 25, 3) pixel x, y and
    confidence, in stamp order with duplicate stamps dropped; ``K`` (3, 3) and ``image_size``
    (W, H) from the last camera_info (None when none was recorded); ``skipped`` [(stamp,
    reason)] for messages that are not a pair of BODY_25 blocks or hold NaN/inf;
    ``others`` (N,) [{track id: (2, 25, 3) real, mirror}]: each frame's further pairs (several
    people; empty dicts for one); ``tracks`` (N,) the track id of each frame's first pair;
    ``truncated``: the file was not closed (the recorder killed), and was read up to its
    last complete chunk.
    Raises FileNotFoundError, or ValueError when the file holds no usable observation.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f'{path}: no such capture file')
    by_stamp, others, first, skipped, camera = {}, {}, {}, [], None
    repairs = Repairs()  # confidences outside [0, 1], clamped (validation.py)
    messages, truncated = _decoded_messages(path, [topic, camera_topic])
    for name, msg in messages:
        if name == camera_topic:
            camera = msg
            continue
        t = _stamp(msg.header)
        pts = np.array([(p.x, p.y, p.z) for p in msg.polygon.points], dtype=np.float64)
        if len(pts) != 2 * BODY25 and (not len(pts) or len(pts) % obs_layout.BLOCK):
            skipped.append((t, f'{len(pts)} points, not two BODY_25 people'))
        elif not np.all(np.isfinite(pts)):
            skipped.append((t, 'keypoints contain NaN or inf'))
        elif t in by_stamp:
            skipped.append((t, 'duplicate stamp'))
        else:
            try:  # several people: the pair of the lowest track id, and the others
                entries = obs_layout.decode(pts, repairs=repairs)
            except ValueError as exc:
                skipped.append((t, str(exc)))
                continue
            pair = obs_layout.primary(entries)
            if pair is None:
                skipped.append((t, 'no person/reflection pair'))
                continue
            by_stamp[t] = np.stack([pair.real, pair.mirror])
            first[t] = pair.track
            others[t] = {e.track: np.stack([e.real, e.mirror]) for e in entries
                         if e.kind == 'pair' and e is not pair}
    if not by_stamp:
        raise ValueError(f'{path}: no usable {topic} message (PolygonStamped, two BODY_25 '
                         'people)' + (' (the file is cut short)' if truncated else ''))
    stamps = np.array(sorted(by_stamp))
    pairs = np.stack([by_stamp[t] for t in stamps])  # (N, 2, 25, 3)
    K = size = None
    if camera is not None and float(camera.k[0]) > 0:
        K = np.asarray(camera.k, dtype=np.float64).reshape(3, 3)
        size = (int(camera.width), int(camera.height))
    return {'stamps': stamps, 'real': pairs[:, 0], 'mirror': pairs[:, 1], 'K': K,
            'image_size': size, 'skipped': skipped, 'truncated': truncated,
            'repairs': repairs,
            'others': [others[t] for t in stamps],
            'tracks': np.array([first[t] for t in stamps], dtype=np.int64)}


def capture_to_annotations(path, out_dir, image_size=None, topic='/observation'):
    """Write a capture's observations as ``out_dir/NNNNNN.json`` (EasyMocap layout; each
    tracked pair in a slot k, personID 2k the person and 2k + 1 the reflection, numbered as
    ``mirror-pose detect`` numbers its pairs (:class:`~mirror_pose_ros.io.annotations.
    PairSlots`): a track keeps its slot while it is in the stream, a new one takes the lowest
    free slot, so a one-pair stream is 0 / 1 throughout; ``stamp`` in seconds).
    ``image_size`` (W, H) is needed when the capture has no camera_info. Returns
    :func:`read_capture`'s dict plus ``folder`` and ``slots`` {track id: its (last) slot}."""
    cap = read_capture(path, topic=topic)
    size = cap['image_size'] or (tuple(image_size) if image_size else None)
    if size is None:
        raise ValueError(f'{path}: no camera_info recorded; pass the image size')
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # (Before: slot 0 was each frame's lowest track, so when that track left, the next
    # lowest moved into slot 0 and its person was split between two slots.)
    slots, numbering = {}, PairSlots()
    for i, (real, mirror) in enumerate(zip(cap['real'], cap['mirror'])):
        pairs = {int(cap['tracks'][i]): (real, mirror), **cap['others'][i]}
        people = []
        for track, k in sorted(numbering.assign_tracks(sorted(pairs)).items(),
                               key=lambda item: item[1]):
            slots[track] = k
            people += [(2 * k, pairs[track][0]), (2 * k + 1, pairs[track][1])]
        write_easymocap_frame(out / f'{i:06d}.json', f'images/{i:06d}.jpg', size,
                              people, K=cap['K'], extra={'stamp': float(cap['stamps'][i])})
    cap['folder'] = out
    cap['slots'] = slots
    cap['image_size'] = size
    return cap

"""ROS messages <-> core types, at the edge of the ROS layer (standard messages only).

Conventions (see msg_docs/):
* 2D keypoints ride in geometry_msgs/PolygonStamped: points x, y in pixels, z = confidence
  (0 = missing), people in consecutive blocks of the format's size (BODY_25: 25, COCO-17:
  17). The paired ``observation`` topic carries two blocks of 25: the real person, then
  the reflection in the labels a detector gives it; or, for several people, blocks of 51
  (a header point with the track id, then the pair: io/observations.py).
  header.frame_id = camera optical frame; header.stamp = the image's stamp.
* fit/smpl is sensor_msgs/JointState with named scalar entries (``betas_0``..``betas_9``,
  ``global_orient_x/y/z``, ``body_pose_0``..``body_pose_68``, ``transl_x/y/z``; the
  reflection under ``mirror/`` names), in ``position``.
"""

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Point32, Polygon, PolygonStamped, Pose, PoseArray, \
    PoseStamped, Quaternion, Transform, TransformStamped, Vector3
from sensor_msgs.msg import CameraInfo, JointState
from std_msgs.msg import Header

from mirror_pose_ros.io import observations as obs_layout
from mirror_pose_ros.types import BodyParams, Camera, Observation
from mirror_pose_ros.validation import check_camera, check_keypoints, normal_from_quaternion

BLOCK = {'body25': 25, 'coco17': 17}
# sensor_msgs/Image encodings read: name -> (channels, cv2 conversion to RGB or None).
ENCODINGS = {'rgb8': (3, None), 'bgr8': (3, 'BGR2RGB'), 'rgba8': (4, 'RGBA2RGB'),
             'bgra8': (4, 'BGRA2RGB'), 'mono8': (1, 'GRAY2RGB')}


def image_to_rgb(msg):
    """(H, W, 3) uint8 RGB of a sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) or a
    sensor_msgs/CompressedImage (JPEG, PNG). ValueError naming the problem."""
    import cv2
    if hasattr(msg, 'format'):  # CompressedImage
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f'compressed image ({msg.format or "no format"}): not decodable')
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if msg.encoding not in ENCODINGS:
        raise ValueError(f'image encoding {msg.encoding!r} not supported '
                         f'({", ".join(ENCODINGS)})')
    channels, conversion = ENCODINGS[msg.encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h < 1 or w < 1 or step < w * channels or len(msg.data) < h * step:
        raise ValueError(f'image {w}x{h} step {step}: {len(msg.data)} bytes of data is not '
                         'a whole image')
    arr = np.frombuffer(bytes(msg.data), np.uint8)[:h * step].reshape(h, step)
    arr = arr[:, :w * channels].reshape(h, w, channels)
    if conversion is None:
        return np.ascontiguousarray(arr)
    return cv2.cvtColor(np.ascontiguousarray(arr), getattr(cv2, 'COLOR_' + conversion))


def rgb_to_image(rgb, stamp, frame_id='camera_optical', encoding='bgr8'):
    """sensor_msgs/Image of an (H, W, 3) uint8 RGB array (``encoding`` rgb8 or bgr8)."""
    from sensor_msgs.msg import Image
    data = rgb[..., ::-1] if encoding == 'bgr8' else rgb
    h, w = rgb.shape[:2]
    return Image(header=Header(stamp=stamp, frame_id=frame_id), height=h, width=w,
                 encoding=encoding, is_bigendian=0, step=w * 3,
                 data=np.ascontiguousarray(data).tobytes())


def rgb_to_compressed(rgb, stamp, frame_id='camera_optical', quality=90):
    """sensor_msgs/CompressedImage (JPEG) of an (H, W, 3) uint8 RGB array."""
    import cv2
    from sensor_msgs.msg import CompressedImage
    ok, buf = cv2.imencode('.jpg', rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    return CompressedImage(header=Header(stamp=stamp, frame_id=frame_id), format='jpeg',
                           data=buf.tobytes())


def stamp_to_sec(stamp):
    """Seconds (float) of a builtin_interfaces/Time."""
    return stamp.sec + stamp.nanosec * 1e-9


def sec_to_stamp(t):
    """builtin_interfaces/Time of ``t`` seconds, rounded to the nanosecond (101.9999999999
    is 102 s 0 ns, not 101 s 0 ns)."""
    sec, nanosec = divmod(int(round(t * 1e9)), 1000000000)
    return Time(sec=sec, nanosec=nanosec)


def people_to_polygon(people, stamp, frame_id='camera_optical'):
    """PolygonStamped from a list of (K, 3) keypoint arrays."""
    pts = [Point32(x=float(x), y=float(y), z=float(c)) for kp in people for x, y, c in kp]
    return PolygonStamped(header=Header(stamp=stamp, frame_id=frame_id),
                          polygon=Polygon(points=pts))


def polygon_to_people(msg, fmt='body25', max_people=None, image_size=None, repairs=None):
    """List of (K, 3) arrays from a PolygonStamped. Raises ValueError (message says why):
    not whole people, more than ``max_people`` (checked before the points are read),
    or values that :func:`~mirror_pose_ros.validation.check_keypoints` refuses (its
    confidence repairs counted in ``repairs``)."""
    k = BLOCK[fmt]
    n = len(msg.polygon.points)
    if n == 0 or n % k:
        raise ValueError(f'{n} points is not a whole number of {fmt} people ({k} each)')
    if max_people is not None and n // k > max_people:
        raise ValueError(f'{n // k} people in one message, more than max_people '
                         f'{max_people}')
    arr = np.array([(p.x, p.y, p.z) for p in msg.polygon.points], dtype=np.float64)
    arr = check_keypoints(arr.reshape(-1, k, 3), image_size, repairs=repairs)
    return list(arr)


def observation_to_msg(obs, stamp, frame_id='camera_optical'):
    """The observation topic's PolygonStamped of an Observation (one pair: 50 points)."""
    return people_to_polygon([obs.real, obs.mirror], stamp, frame_id)


def entries_to_msg(entries, stamp, frame_id='camera_optical'):
    """The observation topic's PolygonStamped of tracked entries
    (:class:`~mirror_pose_ros.io.observations.Entry`; msg_docs/observation.md)."""
    pts = [Point32(x=float(x), y=float(y), z=float(c)) for x, y, c in obs_layout.encode(entries)]
    return PolygonStamped(header=Header(stamp=stamp, frame_id=frame_id),
                          polygon=Polygon(points=pts))


def msg_to_entries(msg, image_size=None, repairs=None):
    """The tracked entries of an observation message (one pair or several); ValueError
    naming the problem; confidence repairs counted in ``repairs``."""
    pts = np.array([(p.x, p.y, p.z) for p in msg.polygon.points], dtype=np.float64)
    return obs_layout.decode(pts.reshape(-1, 3), image_size, repairs)


def msg_to_observation(msg, image_size):
    """An Observation from the observation topic: its pair, or with several people the
    pair of the lowest track id; ValueError naming the problem (none paired included)."""
    pair = obs_layout.primary(msg_to_entries(msg, image_size))
    if pair is None:
        raise ValueError('observation: no person/reflection pair in it')
    return Observation(real=pair.real, mirror=pair.mirror, image_size=image_size,
                       stamp=stamp_to_sec(msg.header.stamp), frame=msg.header.frame_id)


def camera_to_msg(camera, image_size, stamp, frame_id='camera_optical'):
    """A CameraInfo of a Camera and its image size."""
    K = camera.K
    w, h = image_size
    return CameraInfo(header=Header(stamp=stamp, frame_id=frame_id), width=int(w), height=int(h),
                      distortion_model='plumb_bob', d=[0.0] * 5,
                      k=[float(v) for v in K.reshape(-1)],
                      r=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                      p=[float(K[0, 0]), 0.0, float(K[0, 2]), 0.0, 0.0, float(K[1, 1]),
                         float(K[1, 2]), 0.0, 0.0, 0.0, 1.0, 0.0])


def msg_to_camera(msg):
    """(Camera, (width, height)) from a CameraInfo; ValueError (naming the field) for
    intrinsics :func:`~mirror_pose_ros.validation.check_camera` refuses."""
    size = (int(msg.width), int(msg.height))
    K = check_camera(np.array(msg.k, dtype=np.float64).reshape(3, 3), size, 'camera_info')
    return Camera(K, 'camera_info'), size


def quaternion_z_to(n):
    """Quaternion (x, y, z, w) rotating +Z onto the unit vector n."""
    z = np.array([0.0, 0.0, 1.0])
    n = np.asarray(n, dtype=np.float64) / np.linalg.norm(n)
    c = float(z @ n)
    if c < -1 + 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    axis = np.cross(z, n)
    q = np.array([axis[0], axis[1], axis[2], 1.0 + c])
    q /= np.linalg.norm(q)
    return tuple(float(v) for v in q)


def plane_to_msg(normal, offset, stamp, frame_id='camera_optical'):
    """PoseStamped: position = the plane point nearest the camera (d n), z axis = normal."""
    n = np.asarray(normal, dtype=np.float64)
    p = n * float(offset)
    x, y, z, w = quaternion_z_to(n)
    return PoseStamped(header=Header(stamp=stamp, frame_id=frame_id),
                       pose=Pose(position=Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                 orientation=Quaternion(x=x, y=y, z=z, w=w)))


def msg_to_plane(msg):
    """(unit normal (3,), offset) from a PoseStamped written by plane_to_msg; ValueError
    for a non-finite or non-unit quaternion, or a non-finite position."""
    q = msg.pose.orientation
    normal = normal_from_quaternion((q.x, q.y, q.z, q.w), 'mirror/plane orientation')
    p = msg.pose.position
    if not np.all(np.isfinite([p.x, p.y, p.z])):
        raise ValueError('mirror/plane position: contains NaN or inf')
    return normal, float(normal @ np.array([p.x, p.y, p.z]))


SMPL_FIELDS = (('betas', 10), ('global_orient', 3), ('body_pose', 69), ('transl', 3))


def smpl_names(prefix=''):
    """The JointState names of fit/smpl (``prefix``: '' or 'mirror/')."""
    names = []
    for field, size in SMPL_FIELDS:
        if size == 3 and field != 'body_pose':
            names += [f'{prefix}{field}_{a}' for a in 'xyz']
        else:
            names += [f'{prefix}{field}_{i}' for i in range(size)]
    return names


def smpl_to_msg(real, mirror, stamp, frame_id='camera_optical'):
    """fit/smpl: the real body's (and the reflection's) SMPL parameters as a JointState."""
    names, values = [], []
    for prefix, params in (('', real), ('mirror/', mirror)):
        if params is None:
            continue
        names += smpl_names(prefix)
        for field, size in SMPL_FIELDS:
            values += [float(v) for v in np.asarray(getattr(params, field))[:size]]
    return JointState(header=Header(stamp=stamp, frame_id=frame_id), name=names,
                      position=values)


def msg_to_smpl(msg):
    """Decode fit/smpl: returns (real BodyParams, mirror BodyParams or None)."""
    table = dict(zip(msg.name, msg.position))

    def params(prefix):
        if f'{prefix}betas_0' not in table:
            return None
        out = {}
        for field, _ in SMPL_FIELDS:
            out[field] = np.array([table[n] for n in smpl_names(prefix)
                                   if n.startswith(f'{prefix}{field}_')])
        return BodyParams(**out)
    return params(''), params('mirror/')


def points_to_pose_array(points, stamp, frame_id='camera_optical'):
    """A PoseArray of 3D points (N, 3), identity orientations."""
    return PoseArray(header=Header(stamp=stamp, frame_id=frame_id),
                     poses=[Pose(position=Point(x=float(x), y=float(y), z=float(z)),
                                 orientation=Quaternion(w=1.0)) for x, y, z in points])


def frames_to_tf(frames, stamp, camera_frame='camera_optical'):
    """A tf2_msgs/TFMessage of [(child frame, parent frame or None: ``camera_frame``,
    position (3,), quaternion (4,) x y z w)] (body/frames.py)."""
    from tf2_msgs.msg import TFMessage  # (built at install: tools/build_interfaces.sh)
    return TFMessage(transforms=[TransformStamped(
        header=Header(stamp=stamp, frame_id=parent or camera_frame), child_frame_id=name,
        transform=Transform(
            translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))))
        for name, parent, t, q in frames])


def _sequence_layout(data, key, size):
    """(head up to the element count, padding after it, tail after the element) of a
    serialized message holding one sentinel element (its first bytes ``key``, ``size``
    bytes long) in a sequence; ValueError where the layout is not CDR as expected."""
    if data[:2] not in (b'\x00\x01', b'\x00\x03'):  # CDR / PL_CDR little-endian only
        raise ValueError(f'unsupported encapsulation {data[:2]!r}')
    at = data.find(key)
    if at < 0 or data.find(key, at + 1) >= 0:
        raise ValueError('sentinel element not found exactly once')
    count = next((c for c in (at - 4, at - 8)
                  if c >= 4 and int.from_bytes(data[c:c + 4], 'little') == 1), None)
    if count is None:
        raise ValueError('element count not found before the sequence')
    return data[:count], data[count + 4:at], data[at + size:]


class PoseArraySplicer:
    """Serialized ``geometry_msgs/PoseArray`` messages of points (N, 3) with identity
    orientations (what :func:`points_to_pose_array` builds), at any stamp, in one copy.

    Building 25 Pose objects and serializing them took ~0.3 ms a message; the fitting node
    publishes two per body and frame. As :class:`PointsSplicer`: the middleware serializes
    a template once (a sentinel stamp and one sentinel pose), the stamp's 8 bytes and the
    poses (56 bytes each, 7 float64: a multiple of every CDR alignment) are replaced, and
    the constructor checks that spliced messages read back as the serializer's own
    (ValueError where the layout differs). The frame id is the splicer's.
    """

    STAMP = (1515870810, 173693530)  # sentinel sec, nanosec (0x5A5A5A5A, 0x0A5A5A5A)
    SENTINEL = (1.0e-300, -2.5e-299, 3.75e-298)  # no real coordinate is this small

    def __init__(self, frame_id='camera_optical'):
        from rclpy.serialization import deserialize_message, serialize_message
        self.frame_id = frame_id
        msg = PoseArray(header=Header(stamp=Time(sec=self.STAMP[0], nanosec=self.STAMP[1]),
                                      frame_id=frame_id),
                        poses=[Pose(position=Point(x=self.SENTINEL[0], y=self.SENTINEL[1],
                                                   z=self.SENTINEL[2]),
                                    orientation=Quaternion(w=1.0))])
        data = serialize_message(msg)
        self._head, self._pad, self._tail = _sequence_layout(
            data, np.array(self.SENTINEL, dtype='<f8').tobytes(), 56)
        stamp = np.array(self.STAMP, dtype='<u4').tobytes()
        self._stamp_at = self._head.find(stamp)
        if self._stamp_at < 0 or self._head.find(stamp, self._stamp_at + 1) >= 0:
            raise ValueError('sentinel stamp not found exactly once before the sequence')
        for n, t in ((2, 12.25), (3, 1.0e9 + 0.5)):  # must read back as the serializer's
            pts = np.arange(3 * n, dtype=np.float64).reshape(n, 3) + 0.5
            got = deserialize_message(self.serialize(pts, sec_to_stamp(t)), PoseArray)
            if got != deserialize_message(serialize_message(
                    points_to_pose_array(pts, sec_to_stamp(t), frame_id)), PoseArray):
                raise ValueError('the splice does not reproduce the serializer')

    def serialize(self, points, stamp):
        """points: (N, 3) array-like; stamp: builtin_interfaces/Time -> bytes for
        ``Publisher.publish``."""
        pts = np.asarray(points, dtype='<f8').reshape(-1, 3)
        poses = np.zeros((len(pts), 7), dtype='<f8')
        poses[:, :3] = pts
        poses[:, 6] = 1.0  # orientation (x, y, z, w) = identity
        head = self._head
        return b''.join((head[:self._stamp_at],
                         np.array([stamp.sec], dtype='<i4').tobytes(),
                         np.array([stamp.nanosec], dtype='<u4').tobytes(),
                         head[self._stamp_at + 8:], len(pts).to_bytes(4, 'little'),
                         self._pad, poses.tobytes(), self._tail))


class PointsSplicer:
    """Serialized messages with one long ``geometry_msgs/Point[]`` field, built from a numpy
    array in one copy instead of one Python Point object per point.

    A mesh marker of 4000 triangles is 12000 Points: ~60 ms to build as objects (and tens
    of thousands of objects for the garbage collector), < 1 ms as bytes. The layout comes
    from the middleware's own serializer: the template message, holding one sentinel point
    in the field, is serialized once; the sentinel's 24 bytes are then replaced by the
    points and the element count before them updated. A Point is 24 bytes (3 float64), a
    multiple of every CDR alignment, so the fields after the sequence keep their padding.
    The constructor checks the splice against the middleware (spliced 2- and 3-point
    messages must read back as the serializer's own do; bytes are not compared, the
    serializer leaves padding uninitialized) and raises ValueError where the layout
    differs, e.g. if a DHEADER precedes the sequence.

    Usage: ``splicer = PointsSplicer(MarkerArray(markers=[m]), m)`` where ``m.points`` is
    not set yet; ``splicer.serialize(points)`` -> bytes for ``Publisher.publish``.
    """

    SENTINEL = (1.0e-300, -2.5e-299, 3.75e-298)  # no real coordinate is this small

    def __init__(self, message, holder, field='points'):
        from rclpy.serialization import deserialize_message, serialize_message
        self.message, self.holder, self.field = message, holder, field
        setattr(holder, field, [Point(x=self.SENTINEL[0], y=self.SENTINEL[1],
                                      z=self.SENTINEL[2])])
        self._head, self._pad, self._tail = _sequence_layout(
            serialize_message(message), np.array(self.SENTINEL, dtype='<f8').tobytes(), 24)
        for n in (2, 3):  # the splice must read back as the message it stands for
            pts = np.arange(3 * n, dtype=np.float64).reshape(n, 3) + 0.5
            setattr(holder, field, [Point(x=a, y=b, z=c) for a, b, c in pts.tolist()])
            kind = type(message)
            if deserialize_message(self.serialize(pts), kind) != \
                    deserialize_message(serialize_message(message), kind):
                raise ValueError('the splice does not reproduce the serializer')
        setattr(holder, field, [])

    def serialize(self, points):
        """points: (N, 3) array-like (N >= 0) -> the serialized message (bytes)."""
        pts = np.ascontiguousarray(points, dtype='<f8').reshape(-1, 3)
        return b''.join((self._head, len(pts).to_bytes(4, 'little'), self._pad,
                         pts.tobytes(), self._tail))

"""RViz markers of a fit: skeletons, the mirror plane, and the body mesh (serialized
straight from the vertex array)."""

import torch
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from mirror_pose_ros.body import keypoints as kpfmt
from mirror_pose_ros.ros import convert

REAL, MIRROR, PLANE = (0.2, 0.8, 0.2), (1.0, 0.55, 0.1), (0.6, 0.8, 1.0)


def marker(mid, kind, colour, stamp, frame_id):
    """A Marker of one kind and colour, identity pose, unit scale."""
    m = Marker(type=kind, id=mid, action=Marker.ADD, ns='mirror_pose')
    m.header.stamp, m.header.frame_id = stamp, frame_id
    m.pose.orientation.w = 1.0
    m.color = ColorRGBA(r=colour[0], g=colour[1], b=colour[2], a=1.0)
    m.scale.x = m.scale.y = m.scale.z = 1.0
    return m


def skeleton(mid, kp, colour, stamp, frame_id):
    """A LINE_LIST of the BODY_25 edges of keypoints kp (25, 3), metres."""
    m = marker(mid, Marker.LINE_LIST, colour, stamp, frame_id)
    m.scale.x = 0.02
    m.points = [Point(x=float(kp[i][0]), y=float(kp[i][1]), z=float(kp[i][2]))
                for a, b in kpfmt.edges('body25') for i in (a, b)]
    return m


def plane(mid, res, stamp, frame_id):
    """A thin translucent box on the fitted mirror plane, beside the body."""
    m = marker(mid, Marker.CUBE, PLANE, stamp, frame_id)
    m.color.a = 0.3
    centre = res.keypoints.mean(0)
    n = res.plane_normal
    p = centre - (centre @ n - res.plane_offset) * n
    m.pose = convert.plane_to_msg(n, 0.0, stamp).pose
    m.pose.position = Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
    m.scale.x, m.scale.y, m.scale.z = 1.6, 2.0, 0.01
    return m


def markers_of(res, stamp, frame_id):
    """The per-frame MarkerArray: both skeletons and the plane."""
    out = [skeleton(0, res.keypoints, REAL, stamp, frame_id)]
    if res.mirror_keypoints is not None:
        out.append(skeleton(1, res.mirror_keypoints, MIRROR, stamp, frame_id))
    if res.plane_normal is not None:
        out.append(plane(3, res, stamp, frame_id))
    return MarkerArray(markers=out)


class MeshMarker:
    """The body mesh as one TRIANGLE_LIST, alone in a MarkerArray, serialized (bytes for
    publish): the triangles' corners go in as one array (~2 ms for 4000 faces, model
    forward included) instead of 12000 Point objects (~15-60 ms, and garbage that triggers
    collector pauses in the fitting thread).

    Args:
        model: the body model; faces: how many of its faces to draw (a uniform subset;
            0: all).
    """

    def __init__(self, model, faces=4000):
        self.model = model
        all_faces = model.faces.numpy()
        step = max(1, len(all_faces) // faces) if faces else 1
        self.faces = all_faces[::step]  # (F, 3) vertex indices

    def serialize(self, mid, params, colour, stamp, frame_id):
        """The mesh of ``params`` (BodyParams) as a serialized MarkerArray."""
        t = {k: torch.as_tensor(getattr(params, k), dtype=torch.float32)[None]
             for k in ('betas', 'body_pose', 'global_orient', 'transl')}
        with torch.no_grad():
            v = self.model(**t, return_vertices=True).vertices[0].numpy()
        m = marker(mid, Marker.TRIANGLE_LIST, colour, stamp, frame_id)
        return convert.PointsSplicer(MarkerArray(markers=[m]), m).serialize(
            v[self.faces.reshape(-1)])

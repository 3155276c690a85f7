"""The demo's probe: a node that watches the pipeline's outputs (3D joints, diagnostics,
camera, plane) and turns them into the report's figures."""

import time

import numpy as np

from mirror_pose_ros.ros.demo_report import _percentile, _rate, _shape_summary, \
    mcap_counts, observation_stamps


def record_status(nodes, msg):
    """Each OK status of a DiagnosticArray ``msg`` into ``nodes`` {node name: its last
    OK values} (e.g. keypoint_ingestion's ``subscribers``: the readers its writer has
    matched, which the graph cannot tell)."""
    from mirror_pose_ros.ros import common
    for st in msg.status:
        if st.level == common.OK:
            nodes.setdefault(st.name, {}).update({v.key: v.value for v in st.values})


def matched_readers(nodes, node='keypoint_ingestion'):
    """The readers ``node``'s writer had matched at its last OK diagnostic (0: none yet)."""
    return int(nodes.get(node, {}).get('subscribers', 0))


class OutputProbe:
    """Subscribes to fit/joints3d, diagnostics, camera_info and fit/mirror_plane on
    ``node``; :meth:`report` gives the figures. ``log``: progress lines."""

    def __init__(self, node, log=print):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray, PoseStamped
        from sensor_msgs.msg import CameraInfo

        from mirror_pose_ros.ros import common

        self.log = log
        self.received, self.arrival = {}, {}   # stamp -> joints (25, 3), arrival time
        self.latencies, self.shapes = [], []   # (stamp, ms), (stamp, state, stature)
        self.cams, self.planes = [], []
        self.nodes = {}                        # node name -> its last OK diagnostic values
        self.t_first_out = self.t_last_out = None
        node.create_subscription(PoseArray, 'fit/joints3d', self._on_joints, common.STREAM)
        node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diag, 50)
        node.create_subscription(CameraInfo, 'camera_info', self.cams.append, common.LATCHED)
        node.create_subscription(PoseStamped, 'fit/mirror_plane', self.planes.append,
                                 common.STREAM)

    def _on_joints(self, msg):
        from mirror_pose_ros.ros import convert
        now = time.time()
        self.t_first_out = self.t_first_out or now
        self.t_last_out = now
        stamp = convert.stamp_to_sec(msg.header.stamp)
        self.received[stamp] = np.array([(p.position.x, p.position.y, p.position.z)
                                         for p in msg.poses])
        self.arrival[stamp] = now
        if len(self.received) % 15 == 0:
            self.log(f'  frames out: {len(self.received)}')

    def _on_diag(self, msg):
        from mirror_pose_ros.ros import convert
        record_status(self.nodes, msg)
        for st in msg.status:
            if st.name != 'pose_fitting':
                continue
            kv = {v.key: v.value for v in st.values}
            t = convert.stamp_to_sec(msg.header.stamp)
            if 'latency_ms' in kv:
                self.latencies.append((t, float(kv['latency_ms'])))
            if 'stature_m' in kv:
                self.shapes.append((t, kv['shape'], float(kv['stature_m'])))

    def report(self, frames_in, mcap_path, scene=None, gt=None, frame_of_stamp=None):
        """Frames, rates, latencies (all, and the steady state from 1 s in), accuracy
        against ``gt`` (the clip's gt.npz), the stream's shape and the MCAP counts.
        ``frame_of_stamp``: stamp -> frame index (default: the i-th recorded observation is
        the i-th frame, as when every frame is observed)."""
        received, arrival, lat = self.received, self.arrival, self.latencies
        counts = mcap_counts(mcap_path)
        r = {'frames_in': frames_in, 'frames_out': len(received),
             'output_fps': _rate(list(arrival.values())),
             'latency_p50_ms': _percentile([v for _, v in lat], 50),
             'latency_p99_ms': _percentile([v for _, v in lat], 99),
             'mpjpe_mm': None, 'mrpe_mm': None, 'mrpe_scaled_mm': None,
             'normal_err_deg': None, 'focal_err_pct': None,
             'mcap': str(mcap_path), 'mcap_messages': counts}
        r.update(_shape_summary(self.shapes, received, scene))
        # Steady state: frames stamped at least 1 s after the first one (the first second
        # holds the cold start, ~0.2-0.3 s, during which the fitting queue drops frames).
        # (and from 0.5 s: issue 16's 60 fps bar counts from there)
        if received:
            # (half a frame of tolerance: a source locked onto its timer's ticks may stamp
            # frame 1 on a little less than a period after frame 0; live/timing.py)
            spacing = np.diff(sorted(received))
            slack = 0.5 * float(np.median(spacing)) if len(spacing) else 0.0

            def window(after_s):
                start = min(received) + after_s - slack
                return ([arrival[t] for t in received if t >= start],
                        [v for t, v in lat if t >= start])
            steady, late = window(1.0)
            r.update(frames_out_steady=len(steady), output_fps_steady=_rate(steady),
                     latency_p50_ms_steady=_percentile(late, 50),
                     latency_p99_ms_steady=_percentile(late, 99))
            out, late = window(0.5)
            r.update(frames_out_half=len(out), latency_p99_ms_half=_percentile(late, 99))
        if gt is not None and received:
            r.update(self._accuracy(mcap_path, gt, frame_of_stamp))
        return r

    def _accuracy(self, mcap_path, gt, frame_of_stamp=None):
        from mirror_pose_ros.eval import metrics
        from mirror_pose_ros.ros import convert

        if frame_of_stamp is None:
            # The i-th recorded observation is the i-th annotation file: stamps -> frames.
            frame_of = {round(t, 6): i for i, t in enumerate(observation_stamps(mcap_path))}
            stamps = [t for t in sorted(self.received) if round(t, 6) in frame_of]
            idx = np.array([frame_of[round(t, 6)] for t in stamps], dtype=int)
        else:
            stamps = [t for t in sorted(self.received)
                      if 0 <= frame_of_stamp(t) < len(gt['kp3d'])]
            idx = np.array([frame_of_stamp(t) for t in stamps], dtype=int)
        pred = np.stack([self.received[s] for s in stamps])
        truth = gt['kp3d'][idx]
        out = {'mpjpe_mm': float(metrics.mpjpe(pred, truth).mean()),
               'pa_mpjpe_mm': float(metrics.pa_mpjpe(pred, truth).mean()),
               'mrpe_mm': float(metrics.mrpe(pred, truth).mean()),
               'mrpe_scaled_mm': float(metrics.scale_aligned_mrpe(pred, truth).mean())}
        if self.planes:
            n, _ = convert.msg_to_plane(self.planes[-1])
            out['normal_err_deg'] = metrics.normal_angle_deg(n, gt['plane_normal'])
        if self.cams:
            f = float(self.cams[-1].k[0])
            out['focal_err_pct'] = 100.0 * abs(f - gt['K'][0, 0]) / gt['K'][0, 0]
        return out

"""keypoint_ingestion: raw 2D detections (topic) or an annotation folder (file source) ->
paired observations (real person, reflection) on ``observation``."""

import numpy as np
from geometry_msgs.msg import PolygonStamped
from rclpy.node import Node

from mirror_pose_ros.body.keypoints import coco17_to_body25
from mirror_pose_ros.detect.pairing import RoleTracker
from mirror_pose_ros.detect.slots import folder_entries
from mirror_pose_ros.io.annotations import folder_repairs, read_folder
from mirror_pose_ros.io.observations import Entry
from mirror_pose_ros.live.timing import SourceSchedule, StreamTiming
from mirror_pose_ros.ros import common, convert
from mirror_pose_ros.validation import Repairs


class KeypointIngestion(Node):
    """Detections (a topic or a folder) to paired observations."""
    def __init__(self, **kwargs):
        super().__init__('keypoint_ingestion', **kwargs)
        self.p = common.declare(self, {
            'source': ('topic', 'topic (subscribe keypoints) or folder (read JSON files)',
                       common.one_of('topic', 'folder')),
            'folder': ('', 'annotation folder for source=folder', None),
            'rate': (30.0, 'frames per second published from a folder', common.positive),
            'format': ('body25', 'keypoint format of the input topic',
                       common.one_of('body25', 'coco17')),
            'min_confidence': (0.1, 'keypoints below this confidence are dropped',
                               common.non_negative),
            'frame_id': ('camera_optical', 'frame of the published observations', None),
            'wait_for_subscribers': (0, 'folder source: wait until this many subscribers '
                                     'listen to observation before publishing',
                                     common.non_negative),
            'max_people': (12, 'keypoints messages with more people are refused (pairing '
                           'compares every two: ~40 ms for 12 on one core)',
                           common.positive),
            'max_ahead_s': (5.0, 'keypoints stamped more than this ahead of the clock are '
                            'refused', common.positive),
            'multi_person': (True, 'topic source: publish every person/reflection pair and '
                             'everyone unpaired, with track ids (msg_docs/observation.md); '
                             'off: the best pair only, as 50 points', None),
        })
        self.pub = self.create_publisher(PolygonStamped, 'observation', common.STREAM)
        self.diag = self.create_publisher(common.DiagnosticArray, 'diagnostics', 10)
        # Roles over time (tracks and votes): one frame's geometry fails in fast motion.
        self.roles = RoleTracker()
        self.dropped = 0
        self.published = 0
        self.unpaired = 0  # people published unpaired (multi_person)
        self.repairs, self._repairs_told = Repairs(), set()  # (validation.Repairs)
        self.finished = False  # (a folder source: every frame published)
        # Order only (no stale skipping here): refuses stamps far ahead of the clock and
        # starts a new timeline after a few stamps before the latest.
        self.timing = StreamTiming(reset_gap_s=float('inf'), skip_stale=False,
                                   max_ahead_s=self.p['max_ahead_s'])
        if self.p['source'] == 'folder':
            frames, errors = read_folder(self.p['folder'])
            for e in errors:
                self.get_logger().warning(f'skipped {e["reason"]}')  # (it names the file)
            self.repairs.merge(folder_repairs(frames))
            common.warn_repairs(self, self.repairs, self._repairs_told)
            self.pairs, pair_errors = folder_entries(frames)
            for e in pair_errors:
                self.get_logger().warning(f'frame {e["frame"]}: {e["reason"]}')
            self.schedule = SourceSchedule(self.p['rate'])  # (its index: the next frame)
            self.timer = self.create_timer(1.0 / self.p['rate'], self.publish_next)
            self.get_logger().info(f'publishing {len(self.pairs)} frames from '
                                   f'{self.p["folder"]} at {self.p["rate"]} fps')
        else:
            self.create_subscription(PolygonStamped, 'keypoints', self.on_keypoints,
                                     common.STREAM)
        self.create_timer(1.0, self._report)

    def _clean(self, kp):
        kp = np.array(kp, dtype=np.float64)
        kp[kp[:, 2] < self.p['min_confidence']] = 0.0
        return kp

    def publish_next(self):
        """Publish every frame whose scheduled time (t0 + index / rate) has come.

        Like a camera, the source keeps its schedule: a late timer call (a busy CPU)
        publishes the frames that fell due meanwhile at once, with their scheduled stamps,
        instead of letting every later stamp drift behind the clock.
        """
        now = self.get_clock().now().nanoseconds * 1e-9
        if self.schedule.t0 is None:
            if self.pub.get_subscription_count() < self.p['wait_for_subscribers']:
                return
            self.schedule.start(now)
        # (locked onto the timer's ticks: a tick a little before its frame is due hands
        # the frame out now, instead of a whole period later)
        due = min(len(self.pairs), self.schedule.due(now))
        sched = self.schedule
        while sched.index < due:
            name, entries = self.pairs[sched.index]
            stamp = convert.sec_to_stamp(sched.stamp(sched.index))
            sched.index += 1
            self.pub.publish(convert.entries_to_msg(  # (one pair of track 0: 50 points)
                [Entry(e.track, e.kind, self._clean(e.real), self._clean(e.mirror))
                 for e in entries], stamp, self.p['frame_id']))
            self.published += 1
        if self.schedule.index >= len(self.pairs):
            self.finished = True
            self.timer.cancel()
            self.get_logger().info(f'finished: {self.published} observations published')

    def on_keypoints(self, msg):
        """One keypoints message: refused, or paired and published."""
        stamp = convert.stamp_to_sec(msg.header.stamp)
        try:
            people = convert.polygon_to_people(msg, self.p['format'], self.p['max_people'],
                                               repairs=self.repairs)
        except ValueError as exc:
            return self._drop(msg, str(exc))
        common.warn_repairs(self, self.repairs, self._repairs_told)
        now = self.get_clock().now().nanoseconds * 1e-9
        verdict = self.timing.admit(stamp, now, now)
        if not verdict.fit:
            return self._drop(msg, verdict.reason)
        if self.p['format'] == 'coco17':
            people = [coco17_to_body25(kp) for kp in people]
        people = [self._clean(kp) for kp in people]
        people = [kp for kp in people if (kp[:, 2] > 0).sum() >= 4]
        if len(people) < 2:
            return self._drop(msg, f'{len(people)} person(s) with keypoints: need the person '
                              'and the reflection')
        frame_id = msg.header.frame_id or self.p['frame_id']
        if self.p['multi_person']:
            pairs = self.roles.update(people)
            if not pairs:
                return self._drop(msg, 'no person/reflection pair found')
            ids = self.roles.last_ids
            entries = [Entry(p.real_track, 'pair', people[p.real], p.mirror_kp) for p in pairs]
            entries += [Entry(ids[i], 'unpaired', people[i], None) for i in self.roles.unpaired]
            self.unpaired += len(self.roles.unpaired)
            self.pub.publish(convert.entries_to_msg(entries, msg.header.stamp, frame_id))
            self.published += 1
            return
        pair = self.roles(people)
        if pair is None:
            return self._drop(msg, 'no person/reflection pair found')
        real, mirror = people[pair.real], pair.mirror_kp
        self.pub.publish(convert.people_to_polygon([real, mirror], msg.header.stamp, frame_id))
        self.published += 1

    def _report(self):
        """Once a second: what was published and dropped, and how many readers matched."""
        self.diag.publish(common.diagnostic(
            self, self.get_clock().now().to_msg(), common.OK, 'ingesting',
            {'published': self.published, 'dropped': self.dropped,
             'unpaired': self.unpaired, 'subscribers': self.pub.get_subscription_count(),
             **common.repair_values(self.repairs)}))

    def _drop(self, msg, reason):
        self.dropped += 1
        self.get_logger().warning(f'keypoints dropped: {reason}')
        self.diag.publish(common.diagnostic(self, msg.header.stamp, common.WARN, reason,
                                            {'dropped': self.dropped,
                                             'published': self.published}))


def main(args=None):
    """Entry point: spin the node until Ctrl-C or SIGTERM."""
    common.spin_node(KeypointIngestion, args)


if __name__ == '__main__':
    main()

"""mcap_player: publishes an MCAP's messages onto their topics, at the recorded timing
scaled by ``rate``, as fast as possible (``rate`` 0), or in lockstep with the fitting node
(``lockstep``: each observation once pose_fitting has answered the previous one)."""

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from mcap.reader import make_reader
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from mirror_pose_ros.ros import common
from mirror_pose_ros.ros.msgdefs import import_message


class McapPlayer(Node):
    """Plays an MCAP file's topics, timed or in lockstep with pose_fitting."""
    def __init__(self, **kwargs):
        super().__init__('mcap_player', **kwargs)
        self.p = common.declare(self, {
            'input': ('capture.mcap', 'MCAP file to play', None),
            'topics': (['observation', 'camera_info', 'mirror/plane'],
                       'topics to publish (the inputs, to replay through the pipeline)', None),
            'rate': (1.0, 'playback speed factor; 0: as fast as possible',
                     common.non_negative),
            'lockstep': (False, 'publish each observation only once pose_fitting has '
                         'answered the previous one on diagnostics (or lockstep_timeout_s '
                         'passed): as fast as the fitting keeps up, no frame queued or '
                         'dropped; the recorded timing and rate are ignored', None),
            'lockstep_timeout_s': (5.0, 'longest wait for an answer in lockstep',
                                   common.positive),
            'start_delay': (1.0, 'seconds to wait for subscribers before playing',
                            common.non_negative),
            'wait_for_subscribers': (1, 'play once observation has matched this many '
                                     'subscribers (0: do not wait)', common.non_negative),
            'match_timeout_s': (10.0, 'longest wait for them', common.positive),
            'exit_when_done': (True, 'stop the node after the last message', None),
        })
        self.pubs, self.sent = {}, 0
        self.answered = set()  # observation stamps (sec, nanosec) pose_fitting answered
        self.answer = threading.Condition()
        if self.p['lockstep']:
            self.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, 100)
        self._create_publishers()
        self.timer = self.create_timer(self.p['start_delay'] or 0.01, self._start)

    def _on_diagnostics(self, msg):
        if any(st.name == 'pose_fitting' for st in msg.status):
            with self.answer:
                self.answered.add((msg.header.stamp.sec, msg.header.stamp.nanosec))
                self.answer.notify_all()

    def _start(self):
        self.timer.cancel()
        # Played off the executor, which delivers the answers (lockstep) and the matches.
        threading.Thread(target=self.play, daemon=True).start()

    def _await_answer(self, stamp):
        key = (stamp.sec, stamp.nanosec)
        with self.answer:
            if not self.answer.wait_for(lambda: key in self.answered,
                                        timeout=self.p['lockstep_timeout_s']):
                self.get_logger().warning(f'no answer for the observation stamped '
                                          f'{key[0]}.{key[1]:09d}: playing on')

    def _create_publishers(self):
        """A publisher per wanted topic of the file, made at start-up so that they match
        their subscribers during ``start_delay``."""
        wanted = {self.resolve_topic_name(t) for t in self.p['topics']}
        with open(self.p['input'], 'rb') as fh:
            summary = make_reader(fh).get_summary()
        for channel in summary.channels.values():
            if channel.topic not in wanted or channel.topic in self.pubs:
                continue
            type_name = summary.schemas[channel.schema_id].name
            if '/msg/' not in type_name:  # 'pkg/Type' written by other tools
                type_name = type_name.replace('/', '/msg/', 1)
            cls = import_message(type_name)
            qos = common.LATCHED if channel.topic.endswith(('camera_info', 'mirror/plane')) \
                else common.STREAM
            self.pubs[channel.topic] = (self.create_publisher(cls, channel.topic, qos), cls)

    def _await_subscribers(self):
        """Until the observation publisher has matched ``wait_for_subscribers`` readers: an
        observation published before the fitting node's reader matched is lost (volatile
        QoS), and a fixed delay is not enough on a loaded machine."""
        entry = self.pubs.get(self.resolve_topic_name('observation'))
        need = self.p['wait_for_subscribers']
        if entry is None or need == 0:
            return
        deadline = time.monotonic() + self.p['match_timeout_s']
        while entry[0].get_subscription_count() < need:
            if time.monotonic() > deadline:
                self.get_logger().warning(
                    f'observation matched {entry[0].get_subscription_count()} of {need} '
                    f'subscribers after {self.p["match_timeout_s"]:.0f} s: playing anyway')
                return
            time.sleep(0.05)

    def play(self):
        """Publish what is due."""
        observation = self.resolve_topic_name('observation')
        self._await_subscribers()
        with open(self.p['input'], 'rb') as fh:
            reader = make_reader(fh)
            t_first = wall0 = None
            for _, channel, message in reader.iter_messages(topics=sorted(self.pubs)):
                pub, cls = self.pubs[channel.topic]
                if self.p['rate'] > 0 and not self.p['lockstep']:
                    if t_first is None:
                        t_first, wall0 = message.log_time, time.monotonic()
                    due = wall0 + (message.log_time - t_first) * 1e-9 / self.p['rate']
                    time.sleep(max(0.0, due - time.monotonic()))
                msg = deserialize_message(message.data, cls)
                pub.publish(msg)
                self.sent += 1
                if self.p['lockstep'] and channel.topic == observation:
                    self._await_answer(msg.header.stamp)
        self.get_logger().info(f'played {self.sent} messages from {self.p["input"]}')
        if self.p['exit_when_done']:
            time.sleep(0.5)  # let the last messages leave
            self.context.try_shutdown()


def main(args=None):
    """Entry point: spin the node until Ctrl-C or SIGTERM."""
    common.spin_node(McapPlayer, args)


if __name__ == '__main__':
    main()

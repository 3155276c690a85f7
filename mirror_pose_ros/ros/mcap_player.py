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
            'exit_when_done': (True, 'stop the node after the last message', None),
        })
        self.pubs, self.sent = {}, 0
        self.answered = set()  # observation stamps (sec, nanosec) pose_fitting answered
        self.answer = threading.Condition()
        if self.p['lockstep']:
            self.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, 100)
        self.timer = self.create_timer(self.p['start_delay'] or 0.01, self._start)

    def _on_diagnostics(self, msg):
        if any(st.name == 'pose_fitting' for st in msg.status):
            with self.answer:
                self.answered.add((msg.header.stamp.sec, msg.header.stamp.nanosec))
                self.answer.notify_all()

    def _start(self):
        self.timer.cancel()
        if self.p['lockstep']:  # played off the executor, which delivers the answers
            threading.Thread(target=self.play, daemon=True).start()
        else:
            self.play()

    def _await_answer(self, stamp):
        key = (stamp.sec, stamp.nanosec)
        with self.answer:
            if not self.answer.wait_for(lambda: key in self.answered,
                                        timeout=self.p['lockstep_timeout_s']):
                self.get_logger().warning(f'no answer for the observation stamped '
                                          f'{key[0]}.{key[1]:09d}: playing on')

    def play(self):
        """Publish what is due."""
        wanted = {self.resolve_topic_name(t) for t in self.p['topics']}
        observation = self.resolve_topic_name('observation')
        with open(self.p['input'], 'rb') as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            channels = {c.id: c for c in summary.channels.values()}
            # Publishers first (and a moment to match), so playback timing is not disturbed.
            for channel in channels.values():
                if channel.topic not in wanted or channel.topic in self.pubs:
                    continue
                type_name = summary.schemas[channel.schema_id].name
                if '/msg/' not in type_name:  # 'pkg/Type' written by other tools
                    type_name = type_name.replace('/', '/msg/', 1)
                cls = import_message(type_name)
                qos = common.LATCHED if channel.topic.endswith(('camera_info', 'mirror/plane')) \
                    else common.STREAM
                self.pubs[channel.topic] = (self.create_publisher(cls, channel.topic, qos), cls)
            time.sleep(0.5)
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
        del channels
        self.get_logger().info(f'played {self.sent} messages from {self.p["input"]}')
        if self.p['exit_when_done']:
            time.sleep(0.5)  # let the last messages leave
            self.context.try_shutdown()


def main(args=None):
    """Entry point: spin the node until Ctrl-C or SIGTERM."""
    common.spin_node(McapPlayer, args)


if __name__ == '__main__':
    main()

"""mcap_player: publishes an MCAP's messages onto their topics, at the recorded timing
scaled by ``rate`` (0: as fast as possible)."""

import time

from mcap.reader import make_reader
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from mirror_pose_ros.ros import common
from mirror_pose_ros.ros.msgdefs import import_message


class McapPlayer(Node):
    def __init__(self, **kwargs):
        super().__init__('mcap_player', **kwargs)
        self.p = common.declare(self, {
            'input': ('capture.mcap', 'MCAP file to play', None),
            'topics': (['observation', 'camera_info', 'mirror/plane'],
                       'topics to publish (the inputs, to replay through the pipeline)', None),
            'rate': (1.0, 'playback speed factor; 0: as fast as possible',
                     common.non_negative),
            'start_delay': (1.0, 'seconds to wait for subscribers before playing',
                            common.non_negative),
            'exit_when_done': (True, 'stop the node after the last message', None),
        })
        self.pubs, self.sent = {}, 0
        self.timer = self.create_timer(self.p['start_delay'] or 0.01, self.play)

    def play(self):
        self.timer.cancel()
        wanted = {self.resolve_topic_name(t) for t in self.p['topics']}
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
                if self.p['rate'] > 0:
                    if t_first is None:
                        t_first, wall0 = message.log_time, time.monotonic()
                    due = wall0 + (message.log_time - t_first) * 1e-9 / self.p['rate']
                    time.sleep(max(0.0, due - time.monotonic()))
                pub.publish(deserialize_message(message.data, cls))
                self.sent += 1
        del channels
        self.get_logger().info(f'played {self.sent} messages from {self.p["input"]}')
        if self.p['exit_when_done']:
            time.sleep(0.5)  # let the last messages leave
            self.context.try_shutdown()


def main(args=None):
    common.spin_node(McapPlayer, args)


if __name__ == '__main__':
    main()

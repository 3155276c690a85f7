"""mcap_recorder: records topics through raw (serialized) subscriptions into a rosbag2-style
MCAP file (ros2msg schemas, cdr encoding); closes the file on SIGINT / SIGTERM so every
message received before the signal is readable.

Crash safety: the open chunk is written out and the file fsync'ed every ``flush_period_s``
(1 s) and whenever it reaches ``chunk_size`` bytes (1 MB), so a SIGKILL or a power loss
loses at most the last second (or megabyte) of messages. Such a file has no summary or
index; ``mirror-pose fit capture.mcap`` (io/capture.py) reads it up to its last complete
chunk, as any non-seeking MCAP reader does.
"""

import os
import time

from mcap.writer import CompressionType, Writer
from rclpy.node import Node

from mirror_pose_ros.ros import common
from mirror_pose_ros.ros.msgdefs import import_message, message_definition

DEFAULT_TOPICS = ['observation', 'camera_info', 'mirror/plane', 'fit/smpl', 'fit/joints3d',
                  'fit/mirror_joints3d', 'fit/mirror_plane', 'diagnostics', '/tf']


class McapRecorder(Node):
    """Records topics to an MCAP file, flushed every flush_period_s."""
    def __init__(self, **kwargs):
        super().__init__('mcap_recorder', **kwargs)
        self.p = common.declare(self, {
            'output': ('capture.mcap', 'MCAP file to write', None),
            'topics': (DEFAULT_TOPICS, 'topics to record (relative names)', None),
            'flush_period_s': (1.0, 'write out the open chunk and fsync at least this often '
                               '(the most a SIGKILL or power loss can lose; 0: only at '
                               'chunk_size)', common.non_negative),
            'chunk_size': (1024 * 1024, 'bytes of messages per chunk (a full chunk is '
                           'written out at once)', common.positive),
        })
        self.fh = open(self.p['output'], 'wb')
        self.writer = Writer(self.fh, compression=CompressionType.ZSTD,
                             chunk_size=self.p['chunk_size'])
        self.writer.start(profile='ros2', library='mirror_pose_ros')
        self.flushes = 0
        if self.p['flush_period_s'] > 0:
            self.flush_timer = self.create_timer(self.p['flush_period_s'], self.flush)
        self.channels, self.counts, self.subs = {}, {}, []
        self.closed = False
        self.pending = {self.resolve_topic_name(t) for t in self.p['topics']}
        self.timer = self.create_timer(0.1, self.discover)
        self.discover()
        self.get_logger().info(f'recording {sorted(self.pending)} to {self.p["output"]}')

    def discover(self):
        """Subscribe to each wanted topic once its type is known on the graph."""
        for name, types in self.get_topic_names_and_types():
            if name not in self.pending or not types:
                continue
            type_name = types[0]
            schema = self.writer.register_schema(name=type_name,  # as rosbag2: pkg/msg/Type
                                                 encoding='ros2msg',
                                                 data=message_definition(type_name).encode())
            channel = self.writer.register_channel(topic=name, message_encoding='cdr',
                                                   schema_id=schema)
            self.channels[name] = channel
            self.counts[name] = 0
            qos = common.offered_qos(self, name, common.LATCHED if name.endswith(
                ('camera_info', 'mirror/plane')) else common.STREAM)
            self.subs.append(self.create_subscription(
                import_message(type_name), name,
                lambda data, name=name: self.write(name, data), qos, raw=True))
            self.pending.discard(name)
        if not self.pending:
            self.timer.cancel()

    def write(self, topic, data):
        """One serialized message of ``topic``."""
        if self.closed:
            return
        now = time.time_ns()
        self.writer.add_message(self.channels[topic], log_time=now, data=bytes(data),
                                publish_time=now, sequence=self.counts[topic])
        self.counts[topic] += 1

    def flush(self):
        """The open chunk to the file, and the file to the disk."""
        if self.closed or not any(self.counts.values()):
            return
        self.writer.flush()
        os.fsync(self.fh.fileno())
        self.flushes += 1

    def close(self):
        """Finish the file (summary and index) and close it."""
        if not self.closed:
            self.closed = True
            self.writer.finish()
            self.fh.close()
            self.get_logger().info(f'closed {self.p["output"]}: {self.counts}')


def main(args=None):
    """Entry point: spin the node until Ctrl-C or SIGTERM."""
    common.spin_node(McapRecorder, args)


if __name__ == '__main__':
    main()

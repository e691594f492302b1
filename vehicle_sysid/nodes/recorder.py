"""Recorder node: writes topics to a rosbag2 directory (MCAP storage) without ros2 bag.

Subscribes raw (serialised CDR, no decoding) to the given topics once their type is
known from the graph, and writes every message with its receive time, so a user without
``ros2 bag`` still gets a bag that ``ros2 bag`` and this product read.

Every ``flush_period`` seconds the chunk in progress is closed, written and fsync'd: if
the recorder is killed (kill -9, power loss) the messages of all but the last period
are on disk in a footer-less MCAP, which ``vehicle-sysid fit`` reads (with a warning
saying how many it recovered).  On a clean stop the bag is completed with its summary
and metadata.yaml as usual.
"""

from __future__ import annotations

import os
import time

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from ..core.errors import SysidError
from ..io.bag import product_typestore
from .common import ParameterError, declare, non_negative, positive, run_node


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__('recorder')
        self.topics = [t for t in declare(self, 'topics', ['/pitch_depth', '/elevator', '/elevator_applied'], 'topics to record') if t]
        self.output = declare(self, 'output', '', 'rosbag2 directory to create (must not exist)')
        self.duration = declare(self, 'duration', 0.0, 'stop after this many wall seconds (0: until shut down)', non_negative)
        self.idle_stop = declare(self, 'stop_after_idle', 0.0,
                                 'stop when no message arrived for this many wall seconds after the first (0: never)', non_negative)
        self.flush_period = declare(self, 'flush_period', 0.5, 'close, write and fsync the chunk in progress this often (s)', positive)
        if not self.output:
            raise ParameterError('parameter output is required (a rosbag2 directory to create)')
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.store = product_typestore()
        try:
            self.writer = Writer(self.output, version=9, storage_plugin=StoragePlugin.MCAP)
            self.writer.open()
        except Exception as err:  # rosbags raises its own WriterError for an existing path
            raise ParameterError(f'cannot create bag {self.output}: {err}') from err
        self.connections: dict = {}
        self.counts: dict[str, int] = {}
        self.started = time.monotonic()
        self.last_message = None
        self.finished = False
        self.create_timer(0.2, self.discover)
        self.create_timer(self.flush_period, self.flush)

    def discover(self) -> None:
        """Subscribe to each topic once the graph tells its type; stop on duration or idleness."""
        names = dict(self.get_topic_names_and_types())
        for topic in self.topics:
            full = topic if topic.startswith('/') else '/' + topic
            if full in self.connections or full not in names:
                continue
            msgtype = names[full][0]
            if msgtype not in self.store.fielddefs:
                self.get_logger().warning(f'{full}: type {msgtype} unknown to the bag typestore; not recorded')
                self.connections[full] = None
                continue
            self.connections[full] = self.writer.add_connection(full, msgtype, typestore=self.store)
            self.counts[full] = 0
            msg_class = _message_class(msgtype)
            qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
            self.create_subscription(msg_class, full, lambda data, t=full: self.on_raw(t, data), qos, raw=True)
            self.get_logger().info(f'recording {full} ({msgtype})')
        now = time.monotonic()
        if self.duration and now - self.started >= self.duration:
            self.finished = True
        if self.idle_stop and self.last_message is not None and now - self.last_message > self.idle_stop:
            self.finished = True

    def on_raw(self, topic: str, data: bytes) -> None:
        conn = self.connections.get(topic)
        if conn is None:
            return
        self.writer.write(conn, time.time_ns(), bytes(data))
        self.counts[topic] += 1
        self.last_message = time.monotonic()

    def flush(self) -> None:
        """Put what has arrived on disk: close the pending MCAP chunk, write it, fsync.

        rosbags' MCAP writer keeps a chunk in memory until it holds 1 MiB (minutes at these
        rates); its ``close_chunk`` is what it calls itself at that size.
        """
        storage = self.writer.storage
        if storage is None or self.finished:
            return
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()
        os.fsync(storage.bio.fileno())

    def close(self) -> None:
        self.writer.close()
        self.get_logger().info(f'wrote {self.output}: ' + ', '.join(f'{t}: {n}' for t, n in self.counts.items()))


def _message_class(msgtype: str):
    import importlib

    pkg, _, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError) as err:
        raise SysidError(f'message type {msgtype} is not importable here ({err})') from err


def main(args: list[str] | None = None) -> int:
    return run_node(RecorderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())

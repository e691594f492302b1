"""``vehicle-sysid echo TOPIC``: print messages as ``ros2 topic echo`` does, for machines without ros2cli."""

from __future__ import annotations

import math
import sys
import time
from typing import Any

from .recorder import _message_class


def to_yaml(msg: Any, indent: int = 0) -> str:
    """The block-YAML form of a message (fields in declaration order, '---' added by the caller)."""
    pad = '  ' * indent
    lines = []
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, 'get_fields_and_field_types'):
            lines.append(f'{pad}{name}:')
            lines.append(to_yaml(value, indent + 1))
        elif isinstance(value, (list, tuple)) or type(value).__name__ == 'array' or hasattr(value, 'tolist'):
            items = list(value.tolist() if hasattr(value, 'tolist') else value)
            if not items:
                lines.append(f'{pad}{name}: []')
            elif hasattr(items[0], 'get_fields_and_field_types'):
                lines.append(f'{pad}{name}:')
                for item in items:
                    body = to_yaml(item, indent + 2).lstrip()
                    lines.append(f'{pad}- {body}')
            else:
                lines.append(f'{pad}{name}:')
                lines.extend(f'{pad}- {_scalar(v)}' for v in items)
        else:
            lines.append(f'{pad}{name}: {_scalar(value)}')
    return '\n'.join(lines)


def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return '.nan' if math.isnan(v) else ('.inf' if v == math.inf else '-.inf' if v == -math.inf else repr(v))
    if isinstance(v, str):
        return repr(v) if (not v or v.strip() != v or ':' in v) else v
    return str(v)


def echo(topic: str, count: int = 0, timeout: float = 0.0, wait: float = 10.0) -> int:
    """Print messages on ``topic``; returns an exit code (1 when the topic never appears)."""
    import rclpy

    rclpy.init()
    node = rclpy.create_node('vehicle_sysid_echo')
    try:
        full = topic if topic.startswith('/') else '/' + topic
        deadline = time.monotonic() + wait
        msgtype = None
        while msgtype is None and time.monotonic() < deadline:
            names = dict(node.get_topic_names_and_types())
            if full in names:
                msgtype = names[full][0]
            else:
                rclpy.spin_once(node, timeout_sec=0.1)
        if msgtype is None:
            print(f'ERROR: topic {full} did not appear within {wait:g} s', file=sys.stderr)
            return 1
        seen = 0

        def on_msg(msg: Any) -> None:
            nonlocal seen
            seen += 1
            print(to_yaml(msg))
            print('---', flush=True)

        node.create_subscription(_message_class(msgtype), full, on_msg, _matching_qos(node, full))
        start = time.monotonic()
        while rclpy.ok() and (count == 0 or seen < count) and (timeout == 0 or time.monotonic() - start < timeout):
            rclpy.spin_once(node, timeout_sec=0.1)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def _matching_qos(node: Any, topic: str) -> Any:
    """Reliable, and transient local when every publisher is (a latched topic's last message arrives at once).

    ``ros2 topic echo`` adapts to its publishers the same way.
    """
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    infos = node.get_publishers_info_by_topic(topic)
    latched = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


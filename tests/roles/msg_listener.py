"""Receives every fixture topic once, writes them as JSON to argv[1], exits 0 (1 on timeout)."""
import json
import sys
import time

import rclpy

sys.path.insert(0, __file__.rsplit('/roles/', 1)[0])
from msg_fixtures import build_messages, to_dict  # noqa: E402
from msg_talker import LATCHED  # noqa: E402


def main():
    out, timeout = sys.argv[1], float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node('msg_listener')
    received = {}
    for topic, msg in build_messages().items():
        node.create_subscription(type(msg), '/roundtrip/' + topic,
                                 lambda m, t=topic: received.setdefault(t, to_dict(m)), LATCHED)
    deadline = time.monotonic() + timeout
    expected = set(build_messages())
    while set(received) != expected and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    with open(out, 'w') as f:
        json.dump(received, f)
    missing = sorted(expected - set(received))
    node.destroy_node()
    rclpy.try_shutdown()
    if missing:
        print('listener: never received', missing, file=sys.stderr)
        sys.exit(1)


if __name__ == '__main__':
    main()

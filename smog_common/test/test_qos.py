"""A publisher with a QoS the protocol's subscriptions cannot match is named once, with the cure."""
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String

from smog_common import qos

WARNING = 'a publisher on /qos_probe offers QoS this subscription cannot match'


def test_a_volatile_publisher_on_a_latched_topic_is_warned_of_once(capfd):
    context = rclpy.Context()   # the session's domain (conftest.py)
    rclpy.init(context=context)
    err, heard = '', []
    try:
        node = rclpy.create_node('qos_listener', context=context)
        qos.subscribe(node, String, '/qos_probe', heard.append, qos.LATEST_IN)
        # Two publishers with ROS's default QoS (reliable, volatile): one line for both.
        talkers = [rclpy.create_node(f'qos_talker_{i}', context=context) for i in range(2)]
        pubs = [t.create_publisher(String, '/qos_probe', 10) for t in talkers]
        executor = SingleThreadedExecutor(context=context)
        for n in [node, *talkers]:
            executor.add_node(n)
        deadline, settle = time.monotonic() + 60, None
        while time.monotonic() < (settle or deadline):
            for p in pubs:
                p.publish(String(data='x'))
            executor.spin_once(timeout_sec=0.05)
            err += capfd.readouterr().err
            if settle is None and WARNING in err:
                settle = time.monotonic() + 1.0   # both publishers are known by now
    finally:
        rclpy.shutdown(context=context)
    assert heard == []
    assert err.count(WARNING) == 1, err
    assert 'Publish with reliability reliable, durability transient_local' in err

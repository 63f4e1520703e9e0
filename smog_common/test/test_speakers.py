"""Who may speak: a protocol topic's messages are refused while a stranger publishes there."""
from collections import Counter
from types import SimpleNamespace

from smog_common.speakers import Speakers, policy, vehicle


class _Graph:
    """The part of an rclpy node Speakers uses, with a graph the test sets."""

    def __init__(self):
        self.publishers = {}
        self.warnings = []

    def resolve_topic_name(self, topic):
        return topic if topic.startswith('/') else f'/drone_0/{topic}'

    def get_publishers_info_by_topic(self, topic):
        return [SimpleNamespace(node_namespace=ns, node_name=name)
                for ns, name in self.publishers.get(topic, [])]

    def get_logger(self):
        return SimpleNamespace(warning=self.warnings.append)


class _Refusals:
    def __init__(self):
        self.counts = Counter()
        self.lines = []

    def refuse(self, kind, what, reason):
        self.counts[kind] += 1
        self.lines.append(reason)

    def count(self, kind):
        self.counts[kind] += 1


def test_only_the_speaker_is_heard_and_a_stranger_for_a_while_after(monkeypatch):
    import smog_common.speakers as speakers
    clock = [100.0]
    monkeypatch.setattr(speakers.time, 'monotonic', lambda: clock[0])
    graph, refusals, got = _Graph(), _Refusals(), []
    s = Speakers(graph, refusals, grace_s=1.0)
    topic, callback = s.guard('waypoint', 'waypoint', got.append, policy('/drone_0'))
    assert topic == '/drone_0/waypoint'
    graph.publishers[topic] = [('/drone_0', 'policy')]
    callback('genuine')
    graph.publishers[topic].append(('/', 'forger'))
    callback('forged')
    callback('forged again')
    assert len(graph.warnings) == 1 and '/forger' in graph.warnings[0]  # named once
    graph.publishers[topic].pop()
    clock[0] += 0.5
    callback('within the grace')
    clock[0] += 0.6
    callback('re-sent')
    assert got == ['genuine', 're-sent'] and refusals.counts['intruder'] == 3
    assert len(refusals.lines) == 1   # counted each time, logged once per intrusion
    graph.publishers[topic].append(('/', 'forger'))
    callback('forged after it came back')
    assert refusals.counts['intruder'] == 4 and len(refusals.lines) == 2


def test_unchecked_hears_everyone():
    graph, got = _Graph(), []
    s = Speakers(graph, _Refusals(), check=False)
    topic, callback = s.guard('/smog/global_state', 'state', got.append, '/assimilator')
    graph.publishers[topic] = [('/', 'forger')]
    callback('m')
    assert got == ['m'] and vehicle('/drone_3/') == '/drone_3/drone'

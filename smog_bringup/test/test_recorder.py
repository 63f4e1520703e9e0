"""The MCAP recorder: what it writes is read back by independent readers (mcap + the
mcap-ros2-support decoder, as Foxglove and rosbag2 read it) field for field; the schema text
is rosbag2's; the rclpy node records a live topic, latched messages included."""
import array
import os
import re
import time

import numpy as np
import pytest
import yaml
from ament_index_python.packages import get_package_share_directory
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from smog_bringup.recorder import (
    DELIMITER,
    McapRecorder,
    message_definition,
    read_messages,
    type_hash,
    type_name,
)
from smog_msgs.msg import GlobalState, Observation, PollutionMap

SEC = 1_000_000_000


def _map(width, height, seed, quantity='concentration', unit='ppm', stamp=(0, 0)):
    values = np.random.default_rng(seed).gamma(0.5, 20.0, width * height).astype(np.float32)
    values[7] = np.nan                         # NaN marks an unknown cell
    m = PollutionMap(width=width, height=height, resolution=5.0, quantity=quantity, unit=unit)
    m.header.stamp.sec, m.header.stamp.nanosec = stamp
    m.header.frame_id = 'map'
    m.origin.x, m.origin.y, m.origin.z = 10.0, -20.0, 2.0
    m.data = array.array('f', values.tobytes())
    return m, values


def _state():
    s = GlobalState(episode=2, step=5, drone_ids=['drone_0', 'drone_1', 'drone_2'],
                    positions=[Point(x=25.0, y=75.0, z=2.0), Point(x=475.0, y=25.0, z=2.0),
                               Point(x=225.0, y=425.0, z=2.0)],
                    budgets=[1800.5, 0.25, 1234.0], active=[True, False, True], done=False)
    s.header.stamp.sec, s.header.stamp.nanosec = 1700000000, 123456789
    s.header.frame_id = 'map'
    s.analysis, _ = _map(10, 10, 1, stamp=(1700000000, 123456789))
    s.variance, _ = _map(10, 10, 2, 'variance', 'ppm^2', stamp=(1700000000, 123456789))
    return s


def _diagnostics():
    d = DiagnosticArray()
    d.header.stamp.sec = 1700000001
    d.status = [DiagnosticStatus(level=bytes([1]), name='assimilator', message='ok',
                                 hardware_id='assimilator',
                                 values=[KeyValue(key='lost', value='0'),
                                         KeyValue(key='step', value='5')])]
    return d


def _decoded(path):
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        header = reader.get_header()
        out = [(s, c, m, d) for s, c, m, d in reader.iter_decoded_messages(log_time_order=True)]
    return header, summary, out


def _map_equal(decoded, msg, values):
    assert (decoded.width, decoded.height) == (msg.width, msg.height)
    assert decoded.resolution == msg.resolution
    assert (decoded.quantity, decoded.unit) == (msg.quantity, msg.unit)
    assert (decoded.origin.x, decoded.origin.y, decoded.origin.z) == \
        (msg.origin.x, msg.origin.y, msg.origin.z)
    assert decoded.header.frame_id == msg.header.frame_id
    assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == \
        (msg.header.stamp.sec, msg.header.stamp.nanosec)
    np.testing.assert_array_equal(np.asarray(decoded.data, dtype=np.float32), values)


def test_messages_read_back_by_the_mcap_ros2_decoder(tmp_path):
    path = tmp_path / 'rec.mcap'
    big, big_values = _map(100, 100, 0, stamp=(42, 7))          # 10,000 cells
    state = _state()
    obs = Observation(drone_id='drone_1', episode=2, step=5, position=Point(x=1.5, y=2.5, z=2.0),
                      cell=13, ppm=87.25, budget_remaining=0.25, landed=True)
    with McapRecorder(path) as rec:
        rec.write('/smog/analysis', big, 100 * SEC)
        rec.write('/smog/global_state', state, 101 * SEC)
        rec.write('/drone_1/observation', obs, 102 * SEC, publish_time_ns=55)
        rec.write('/diagnostics', _diagnostics(), 103 * SEC)
        rec.write('/smog/global_state', state, 104 * SEC)
        assert rec.counts == {'/smog/analysis': 1, '/smog/global_state': 2,
                              '/drone_1/observation': 1, '/diagnostics': 1}
    header, summary, got = _decoded(path)
    assert header.profile == 'ros2'
    assert {s.name: s.encoding for s in summary.schemas.values()} == {
        'smog_msgs/msg/PollutionMap': 'ros2msg', 'smog_msgs/msg/GlobalState': 'ros2msg',
        'smog_msgs/msg/Observation': 'ros2msg', 'diagnostic_msgs/msg/DiagnosticArray': 'ros2msg'}
    assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
    assert summary.statistics.message_count == 5
    assert [c.topic for _, c, _, _ in got] == ['/smog/analysis', '/smog/global_state',
                                               '/drone_1/observation', '/diagnostics',
                                               '/smog/global_state']
    # log_time = the receive time given; publish_time = header stamp, else as given / log time
    assert [m.log_time for _, _, m, _ in got] == [t * SEC for t in (100, 101, 102, 103, 104)]
    assert [m.publish_time for _, _, m, _ in got] == [
        42 * SEC + 7, 1700000000 * SEC + 123456789, 55, 1700000001 * SEC,
        1700000000 * SEC + 123456789]
    assert [m.sequence for _, _, m, _ in got] == [1, 1, 1, 1, 2]

    _map_equal(got[0][3], big, big_values)
    d = got[1][3]
    assert (d.episode, d.step, d.done) == (2, 5, False)
    assert list(d.drone_ids) == state.drone_ids
    assert [(p.x, p.y, p.z) for p in d.positions] == [(p.x, p.y, p.z) for p in state.positions]
    assert list(d.budgets) == list(state.budgets)
    assert list(d.active) == list(state.active)
    _map_equal(d.analysis, state.analysis, np.frombuffer(state.analysis.data, np.float32))
    _map_equal(d.variance, state.variance, np.frombuffer(state.variance.data, np.float32))
    o = got[2][3]
    assert (o.drone_id, o.episode, o.step, o.cell, o.ppm, o.budget_remaining, o.landed) == \
        ('drone_1', 2, 5, 13, 87.25, 0.25, True)
    diag = got[3][3].status[0]
    assert (diag.level, diag.name, [(kv.key, kv.value) for kv in diag.values]) == \
        (1, 'assimilator', [('lost', '0'), ('step', '5')])

    # and back into rclpy messages, equal to what was written: by repr, which shows every
    # field (NaN != NaN; and not by CDR bytes, whose padding is not always zeroed)
    back = list(read_messages(path))
    assert repr(back[1][1]) == repr(state)
    assert back[2][1] == obs
    np.testing.assert_array_equal(np.frombuffer(back[0][1].data, np.float32), big_values)


def _closure(cls, found=None):
    """Every nested message type of cls, from rclpy's own field table (not from .msg text)."""
    found = set() if found is None else found
    for t in cls.get_fields_and_field_types().values():
        t = re.sub(r'^sequence<(.*?)(, \d+)?>$', r'\1', t).split('[')[0]
        if '/' in t and t not in found:
            found.add(t)
            pkg, name = t.split('/')
            _closure(getattr(__import__(f'{pkg}.msg', fromlist=[name]), name), found)
    return found


def _installed(pkg_name):
    pkg, name = pkg_name.split('/')
    with open(os.path.join(get_package_share_directory(pkg), 'msg', f'{name}.msg')) as f:
        return f.read()


def test_schema_text_of_a_nested_type_is_rosbag2s():
    text = message_definition('smog_msgs/msg/GlobalState')
    assert message_definition(GlobalState) == text == message_definition('smog_msgs/GlobalState')
    parts = text.split('\n' + DELIMITER)
    assert parts[0] == _installed('smog_msgs/GlobalState')   # the type itself, no delimiter
    names = [p.split('\n', 1)[0] for p in parts[1:]]
    # depth first, each level's dependencies in sorted order, each type once:
    assert names == ['MSG: geometry_msgs/Point', 'MSG: smog_msgs/Auth',
                     'MSG: smog_msgs/PollutionMap',
                     'MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time']
    for name, part in zip(names, parts[1:]):
        assert part.split('\n', 1)[1] == _installed(name[len('MSG: '):])
    assert {n[len('MSG: '):] for n in names} == _closure(GlobalState)
    assert DELIMITER == '=' * 80 + '\n'
    # a type without nested messages is its .msg text alone
    assert message_definition('builtin_interfaces/msg/Time') == \
        _installed('builtin_interfaces/Time')


def test_channel_metadata_and_errors(tmp_path):
    from smog_common import qos
    path = tmp_path / 'meta.mcap'
    rec = McapRecorder(path, compression='zstd')
    rec.add_topic('/smog/global_state', GlobalState, [qos.LATEST])
    with pytest.raises(ValueError, match='is recorded as'):
        rec.add_topic('/smog/global_state', PollutionMap)
    with pytest.raises(ValueError, match='give msg_type'):
        rec.write('/nowhere', b'\x00\x01\x00\x00', 1)
    with pytest.raises(LookupError):
        rec.add_topic('/x', 'smog_msgs/msg/NoSuchType')
    rec.close()
    rec.close()                                             # idempotent
    with pytest.raises(ValueError, match='closed'):
        rec.write('/smog/global_state', _state(), 1)
    _, summary, _ = _decoded(path)
    (channel,) = summary.channels.values()
    assert channel.metadata['topic_type_hash'] == type_hash(GlobalState)
    assert re.fullmatch(r'RIHS01_[0-9a-f]{64}', channel.metadata['topic_type_hash'])
    (offered,) = yaml.safe_load(channel.metadata['offered_qos_profiles'])
    assert offered['history'] == 'keep_last' and offered['depth'] == 1
    assert offered['reliability'] == 'reliable' and offered['durability'] == 'transient_local'
    assert offered['deadline'] == {'sec': 0, 'nsec': 0}
    assert type_name(GlobalState) == type_name(_state()) == 'smog_msgs/msg/GlobalState'


def test_recorder_node_records_live_and_latched_messages(tmp_path, monkeypatch):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from smog_bringup.recorder import Recorder
    from smog_common import qos

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    context = Context()
    rclpy.init(context=context, domain_id=150 + os.getpid() % 60)
    executor = SingleThreadedExecutor(context=context)
    try:
        pub_node = rclpy.create_node('recorder_test_pub', context=context)
        latched = pub_node.create_publisher(PollutionMap, '/smog/background', qos.LATEST)
        events = pub_node.create_publisher(Observation, '/drone_0/observation', qos.EVENTS)
        background, values = _map(10, 10, 3, stamp=(5, 6))
        latched.publish(background)                  # before the recorder exists
        rec = Recorder(tmp_path / 'live.mcap',
                       [('/smog/background', PollutionMap, qos.LATEST),
                        ('/drone_0/observation', 'smog_msgs/msg/Observation', qos.EVENTS)],
                       context=context)
        executor.add_node(pub_node)
        executor.add_node(rec)
        deadline = time.monotonic() + 10
        while rec.count_subscribers('/drone_0/observation') < 1 or \
                events.get_subscription_count() < 1:
            executor.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline, 'no discovery'
        for step in range(20):
            o = Observation(drone_id='drone_0', episode=0, step=step, cell=step, ppm=step / 4)
            o.header.stamp.sec = 1000 + step
            events.publish(o)
        while rec.recording.message_count < 21:
            executor.spin_once(timeout_sec=0.05)
            assert time.monotonic() < deadline, f'recorded only {rec.recording.counts}'
        rec.close()
        executor.shutdown()
        rec.destroy_node()
        pub_node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    msgs = list(read_messages(tmp_path / 'live.mcap'))
    maps = [m for t, m, _, _ in msgs if t == '/smog/background']
    assert len(maps) == 1
    np.testing.assert_array_equal(np.frombuffer(maps[0].data, np.float32), values)
    obs = [(m, pt) for t, m, _, pt in msgs if t == '/drone_0/observation']
    assert [m.step for m, _ in obs] == list(range(20))
    assert [pt for _, pt in obs] == [(1000 + s) * SEC for s in range(20)]
    _, summary, _ = _decoded(tmp_path / 'live.mcap')
    offered = {c.topic: yaml.safe_load(c.metadata['offered_qos_profiles'])
               for c in summary.channels.values()}
    assert offered['/smog/background'][0]['durability'] == 'transient_local'
    assert offered['/drone_0/observation'][0]['reliability'] == 'reliable'

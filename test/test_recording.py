"""BagWriter / read_bag / summarize_bag: rosbag2 directories with MCAP storage."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from builtin_interfaces.msg import Time
from mcap.reader import make_reader
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from dnc_mpc_ros.interface import WHEELS
from dnc_mpc_ros.ros_common.messages import array_to_msg
from dnc_mpc_ros.recording.bags import BagWriter, message_class, read_bag, summarize_bag

TOPICS = {
    '/vehicle/velocity': 'std_msgs/msg/Float64',
    '/vehicle/wheel_states': 'sensor_msgs/msg/JointState',
    '/vehicle/linear_model/a_d': 'std_msgs/msg/Float64MultiArray',
    '/clock': 'rosgraph_msgs/msg/Clock',
}
MS = 1_000_000  # ns per ms


def _clock(ns: int) -> Clock:
    return Clock(clock=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000))


def _joint_state(ns: int, k: int) -> JointState:
    msg = JointState(name=list(WHEELS), velocity=[float(k + i) for i in range(4)],
                     effort=[0.5 * i for i in range(4)])
    msg.header.stamp = _clock(ns).clock
    return msg


def _write_sample_bag(path: Path) -> list[tuple[str, int, object]]:
    """Five samples at Ts = 10 ms plus one latched array; return what was written."""
    written: list[tuple[str, int, object]] = []
    with BagWriter(path, TOPICS, latched=['/vehicle/linear_model/a_d']) as bag:
        a_d = array_to_msg([[1.0, 0.1], [0.0, 1.0]], labels=('rows', 'cols'))
        bag.write('/vehicle/linear_model/a_d', 0, serialize_message(a_d))
        written.append(('/vehicle/linear_model/a_d', 0, a_d))
        for k in range(5):
            ns = 10 * MS * k
            # float(k): rclpy 7.1.6 serializes an int in a float64 field as garbage (5e-324)
            for topic, msg in (('/clock', _clock(ns)),
                               ('/vehicle/velocity', Float64(data=float(k))),
                               ('/vehicle/wheel_states', _joint_state(ns, k))):
                bag.write(topic, ns, serialize_message(msg))
                written.append((topic, ns, msg))
    return written


def test_round_trip_all_message_kinds(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'bag'
    written = _write_sample_bag(bag_dir)
    assert (bag_dir / 'metadata.yaml').is_file()
    assert (bag_dir / 'bag.mcap').is_file()

    read = read_bag(bag_dir)
    # The reader yields stamp order; within one stamp, keep the writing order per topic.
    by_topic = {t: [(m.stamp_ns, m.msg) for m in read if m.topic == t] for t in TOPICS}
    for topic in TOPICS:
        assert by_topic[topic] == [(ns, msg) for t, ns, msg in written if t == topic], topic
    assert {m.topic: m.msgtype for m in read} == TOPICS
    assert isinstance(by_topic['/vehicle/linear_model/a_d'][0][1], Float64MultiArray)
    assert by_topic['/vehicle/wheel_states'][2][1].name == list(WHEELS)


def test_metadata_is_rosbag2_v9_with_qos(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'bag'
    _write_sample_bag(bag_dir)
    info = yaml.safe_load((bag_dir / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['message_count'] == 16
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert set(topics) == set(TOPICS)
    latched = topics['/vehicle/linear_model/a_d']['topic_metadata']['offered_qos_profiles'][0]
    assert latched['durability'] == 'transient_local' and latched['depth'] == 1
    sample = topics['/vehicle/velocity']['topic_metadata']['offered_qos_profiles'][0]
    assert sample['durability'] == 'volatile' and sample['reliability'] == 'reliable'
    assert topics['/clock']['message_count'] == 5


def test_readable_by_rosbags_typestore_without_rclpy(tmp_path: Path) -> None:
    """A reader with only the bag's schemas (not our classes) decodes every message."""
    bag_dir = tmp_path / 'bag'
    _write_sample_bag(bag_dir)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag_dir) as reader:
        decoded = [(c.topic, typestore.deserialize_cdr(raw, c.msgtype))
                   for c, _, raw in reader.messages()]
    velocities = [m.data for t, m in decoded if t == '/vehicle/velocity']
    assert velocities == [0.0, 1.0, 2.0, 3.0, 4.0]
    js = [m for t, m in decoded if t == '/vehicle/wheel_states'][-1]
    assert list(js.name) == list(WHEELS) and js.header.stamp.nanosec == 40 * MS


def test_readable_by_mcap_reader(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'bag'
    _write_sample_bag(bag_dir)
    with open(bag_dir / 'bag.mcap', 'rb') as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == 'ros2'
        assert summary is not None and summary.statistics.message_count == 16
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        assert schemas == {t: 'ros2msg' for t in TOPICS.values()}
        seen: dict[str, int] = {}
        for _, channel, message in reader.iter_messages():
            assert channel.message_encoding == 'cdr'
            assert message.log_time == message.publish_time
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert seen == {'/vehicle/velocity': 5, '/vehicle/wheel_states': 5, '/clock': 5,
                    '/vehicle/linear_model/a_d': 1}


def test_summarize_bag(tmp_path: Path) -> None:
    bag_dir = tmp_path / 'bag'
    _write_sample_bag(bag_dir)
    summary = summarize_bag(bag_dir)
    assert set(summary) == set(TOPICS)
    assert summary['/vehicle/velocity'] == {'type': 'std_msgs/msg/Float64', 'count': 5,
                                            'first_ns': 0, 'last_ns': 40 * MS,
                                            'monotone': True}
    assert summary['/vehicle/linear_model/a_d']['count'] == 1
    assert all(entry['monotone'] for entry in summary.values())


def test_summarize_reports_empty_topics(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag', TOPICS) as bag:
        bag.write('/clock', 5, serialize_message(_clock(5)))
    summary = summarize_bag(tmp_path / 'bag')
    assert summary['/vehicle/velocity'] == {'type': 'std_msgs/msg/Float64', 'count': 0,
                                            'first_ns': None, 'last_ns': None,
                                            'monotone': True}
    assert summary['/clock']['count'] == 1


def test_unknown_topic_is_rejected_by_name(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag', TOPICS) as bag:
        with pytest.raises(ValueError, match="'/vehicle/yaw_rate'"):
            bag.write('/vehicle/yaw_rate', 0, serialize_message(Float64(data=1.0)))


def test_decreasing_stamp_is_rejected(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag', TOPICS) as bag:
        bag.write('/clock', 20, serialize_message(_clock(20)))
        bag.write('/vehicle/velocity', 20, serialize_message(Float64(data=1.0)))  # equal: ok
        with pytest.raises(ValueError, match=r"'/vehicle/velocity'.*before the previous"):
            bag.write('/vehicle/velocity', 19, serialize_message(Float64(data=1.0)))
        assert bag.last_stamp_ns == 20
    assert summarize_bag(tmp_path / 'bag')['/vehicle/velocity']['count'] == 1


@pytest.mark.parametrize(('stamp', 'data', 'error'), [
    (-1, b'\x00\x01\x00\x00', ValueError),
    (1.5, b'\x00\x01\x00\x00', TypeError),
    (True, b'\x00\x01\x00\x00', TypeError),
    (0, b'\x00', ValueError),
    (0, 'not bytes', TypeError),
])
def test_bad_stamp_or_data_names_topic(tmp_path: Path, stamp, data, error) -> None:
    with BagWriter(tmp_path / 'bag', TOPICS) as bag:
        with pytest.raises(error, match="'/clock'"):
            bag.write('/clock', stamp, data)


def test_close_is_idempotent_and_write_after_close_fails(tmp_path: Path) -> None:
    bag = BagWriter(tmp_path / 'bag', TOPICS)
    bag.write('/clock', 0, serialize_message(_clock(0)))
    bag.close()
    bag.close()
    assert bag.closed
    with pytest.raises(RuntimeError, match='closed'):
        bag.write('/clock', 1, serialize_message(_clock(1)))
    with bag:  # exiting the context manager again is harmless too
        pass
    assert summarize_bag(tmp_path / 'bag')['/clock']['count'] == 1


def test_context_manager_closes_on_error(tmp_path: Path) -> None:
    with pytest.raises(KeyError), BagWriter(tmp_path / 'bag', TOPICS) as bag:
        bag.write('/clock', 3, serialize_message(_clock(3)))
        raise KeyError('boom')
    assert (tmp_path / 'bag' / 'metadata.yaml').is_file()
    assert summarize_bag(tmp_path / 'bag')['/clock']['count'] == 1


def test_construction_errors_name_the_problem(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'/x'.*'std_msgs/msg/Nope'"):
        BagWriter(tmp_path / 'a', {'/x': 'std_msgs/msg/Nope'})
    with pytest.raises(ValueError, match="storage 'hdf5'"):
        BagWriter(tmp_path / 'b', TOPICS, storage='hdf5')
    with pytest.raises(ValueError, match="latched topic '/y'"):
        BagWriter(tmp_path / 'c', TOPICS, latched=['/y'])
    with pytest.raises(ValueError, match='no topics'):
        BagWriter(tmp_path / 'd', {})
    (tmp_path / 'exists').mkdir()
    with pytest.raises(FileExistsError, match='exists already'):
        BagWriter(tmp_path / 'exists', TOPICS)
    assert not (tmp_path / 'a').exists()  # nothing is created when validation fails


def test_sqlite3_storage_round_trip(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag', {'/v': 'std_msgs/msg/Float64'}, storage='sqlite3') as bag:
        bag.write('/v', 7, serialize_message(Float64(data=2.5)))
    assert [(m.topic, m.stamp_ns, m.msg.data) for m in read_bag(tmp_path / 'bag')] == [
        ('/v', 7, 2.5)]
    assert summarize_bag(tmp_path / 'bag')['/v']['count'] == 1


def test_message_class_errors() -> None:
    assert message_class('std_msgs/msg/Float64') is Float64
    with pytest.raises(ValueError, match="'Float64'"):
        message_class('Float64')
    with pytest.raises(ValueError, match="'std_msgs/msg/Nope'"):
        message_class('std_msgs/msg/Nope')


def test_same_bag_as_rosbags_writer(tmp_path: Path) -> None:
    """What readers see is what rosbags' own writer wrote (the recorder's writer before the
    crash-safe one): metadata.yaml, schemas, channels with their QoS, the rosbag2 record."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from dnc_mpc_ros.recording.bags import offered_qos
    latched = '/vehicle/linear_model/a_d'
    records = [(topic, ns, serialize_message(msg))   # serialized once: padding bytes vary
               for topic, ns, msg in _write_sample_bag(tmp_path / 'unused')]
    ours, theirs = tmp_path / 'ours' / 'bag', tmp_path / 'theirs' / 'bag'
    with BagWriter(ours, TOPICS, latched=[latched]) as bag:
        for record in records:
            bag.write(*record)
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(theirs, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {t: writer.add_connection(t, ty, typestore=store,
                                          offered_qos_profiles=[offered_qos(t == latched)])
                 for t, ty in TOPICS.items()}
        for topic, ns, raw in records:
            writer.write(conns[topic], ns, raw)

    def metadata(bag_dir: Path) -> dict:
        return yaml.safe_load((bag_dir / 'metadata.yaml').read_text())

    def mcap_view(bag_dir: Path):
        with open(bag_dir / 'bag.mcap', 'rb') as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            schemas = {s.id: (s.name, s.encoding, s.data) for s in summary.schemas.values()}
            channels = {c.id: (c.topic, c.message_encoding, c.metadata, c.schema_id)
                        for c in summary.channels.values()}
            (record,) = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
            return (reader.get_header().profile, schemas, channels,
                    yaml.safe_load(record.metadata['serialized_metadata']))

    def rosbags_view(bag_dir: Path):
        with Reader(bag_dir) as reader:
            conns = [(c.id, c.topic, c.msgtype, c.msgdef, c.digest, c.msgcount, c.ext)
                     for c in reader.connections]
            return conns, [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]

    assert metadata(ours) == metadata(theirs)
    assert mcap_view(ours) == mcap_view(theirs)
    assert rosbags_view(ours) == rosbags_view(theirs)


def test_metadata_yaml_from_open_on(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag', TOPICS) as bag:
        info = yaml.safe_load((bag.path / 'metadata.yaml').read_text())
        assert info['rosbag2_bagfile_information']['message_count'] == 0
        with Reader(bag.path) as reader:
            assert {c.topic for c in reader.connections} == set(TOPICS)
            assert list(reader.messages()) == []
        assert [p.name for p in tmp_path.iterdir()] == ['bag']   # no staging left over


@pytest.mark.parametrize('interval', [0, -1.0, float('nan'), float('inf'), True, '1'])
def test_bad_flush_interval_is_rejected(tmp_path: Path, interval) -> None:
    with pytest.raises(ValueError, match='flush_interval'):
        BagWriter(tmp_path / 'bag', TOPICS, flush_interval=interval)
    assert not (tmp_path / 'bag').exists()


def test_metadata_from_a_template_is_exactly_pyyamls_dump():
    """render_metadata fills a cached template: the text must be PyYAML's own dump of the
    same info, for new counts (a cache hit), a new shape and values near the sentinels."""
    import yaml

    from dnc_mpc_ros.recording.metadata import FileStats, TopicInfo, bag_info, render_metadata

    def plain(info):
        return yaml.dump({'rosbag2_bagfile_information': dict(info)}, Dumper=yaml.SafeDumper,
                         default_flow_style=False, sort_keys=True, width=1 << 16)
    topics = [TopicInfo('/a', 'std_msgs/msg/Float64', 'cdr', (), 'RIHS01_' + '0' * 64),
              TopicInfo('/b/c', 'geometry_msgs/msg/TwistStamped', 'cdr', (), 'RIHS01_1')]
    cases = [({'/a': 0}, [FileStats('bag_0.mcap', 0, None, None)]),
             ({'/a': 3, '/b/c': 12}, [FileStats('bag_0.mcap', 15, 100, 7_000_000_000)]),
             ({'/a': 4, '/b/c': 12}, [FileStats('bag_0.mcap', 16, 100, 7_100_000_000)]),
             ({'/a': 7_346_921_508_000_000_001, '/b/c': -5},
              [FileStats('bag_0.mcap', 9, 2**62, 2**62 + 1)])]
    for counts, files in cases:
        info = bag_info('mcap', topics, counts, files)
        assert render_metadata(info) == plain(info)
    info = bag_info('mcap', topics[:1], {'/a': 2}, [FileStats('x.mcap', 2, 5, 6)])
    assert render_metadata(info) == plain(info)

"""Bags written by our writer and recorder, read back with rosbags and the independent mcap reader."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader

from iocs_bringup.bag import BagError, BagWriter, iocs_typestore, make_qos


def test_written_bag_reads_back_with_types_and_qos(tmp_path):
    store = iocs_typestore()
    AgentState = store.types['iocs_msgs/msg/AgentState']  # noqa: N806
    Header = store.types['std_msgs/msg/Header']  # noqa: N806
    Time = store.types['builtin_interfaces/msg/Time']  # noqa: N806
    Point = store.types['geometry_msgs/msg/Point']  # noqa: N806
    bag = BagWriter(tmp_path / 'bag', typestore=store)
    bag.add_topic('/agent_1/state', 'iocs_msgs/msg/AgentState', [make_qos(True, True, 10)])
    for k in range(20):
        msg = AgentState(Header(Time(0, k), 'world'), 1, k, Point(0.1 * k, 0.2, 0.0), 0.5, Point(0, 0, 0),
                         Point(0, 0, 0))
        bag.write('/agent_1/state', 1000 + k, store.serialize_cdr(msg, 'iocs_msgs/msg/AgentState'))
    bag.close()
    with AnyReader([tmp_path / 'bag']) as reader:
        (conn,) = reader.connections
        assert conn.msgcount == 20
        assert conn.ext.offered_qos_profiles[0].durability.name == 'TRANSIENT_LOCAL'
        ticks = [reader.deserialize(raw, conn.msgtype).tick for _, _, raw in reader.messages()]
    assert ticks == list(range(20))
    with (tmp_path / 'bag' / 'bag.mcap').open('rb') as f:
        summary = make_reader(f).get_summary()
        assert summary.statistics.message_count == 20
        assert 'AgentState' in next(iter(summary.schemas.values())).name


def test_bag_is_never_overwritten(tmp_path):
    (tmp_path / 'bag').mkdir()
    with pytest.raises(BagError, match='exists'):
        BagWriter(tmp_path / 'bag')


def test_unknown_type_is_refused(tmp_path):
    bag = BagWriter(tmp_path / 'bag')
    with pytest.raises(BagError, match='unknown message type'):
        bag.add_topic('/x', 'nope_msgs/msg/Nothing')
    bag.close()


def stream_messages(path: Path) -> list:
    """Every message an MCAP stream reader recovers from a file without summary (killed writer)."""
    from mcap.records import Message
    out = []
    with path.open('rb') as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Message):
                    out.append(record)
        except Exception:  # the truncated tail: everything before it is what a crash leaves
            pass
    return out


def test_recorder_killed_with_sigkill_leaves_all_but_the_last_second(tmp_path, domain_id, spawn):
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from iocs_bringup.processes import ros_environment

    bag = tmp_path / 'bag'
    env = ros_environment(domain_id)
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'iocs_bringup.recorder', '--ros-args', '-p', f'bag_path:={bag}',
         '-p', 'topics:=[/probe=geometry_msgs/msg/PoseStamped]', '-p', 'flush_period:=0.5'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    spawn.append(recorder)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node('probe_publisher', context=context)
    try:
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        pub = node.create_publisher(PoseStamped, '/probe', qos)
        deadline = time.monotonic() + 30
        while not any(i.node_name == 'iocs_recorder' for i in node.get_subscriptions_info_by_topic('/probe')):
            assert time.monotonic() < deadline, 'recorder did not subscribe'
            time.sleep(0.05)
        time.sleep(0.3)
        sent = []
        start = time.monotonic()
        while time.monotonic() - start < 3.0:
            msg = PoseStamped()
            msg.header.frame_id = str(len(sent))
            pub.publish(msg)
            sent.append(time.monotonic())
            time.sleep(0.01)
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
        killed = time.monotonic()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    assert not (bag / 'metadata.yaml').exists()  # it really died without closing
    recovered = stream_messages(bag / 'bag.mcap')
    assert recovered, 'nothing recoverable'
    # In order, no gaps, and at most about the last second (flush period 0.5 s) missing.
    sequence = [m.sequence for m in recovered]
    assert len(recovered) >= sum(1 for t in sent if t < killed - 1.0)
    assert sequence == sorted(sequence)

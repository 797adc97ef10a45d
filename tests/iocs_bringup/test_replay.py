"""iocs replay: a subscriber receives the recorded messages with their timing and QoS."""

import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from iocs_bringup.bag import BagWriter, iocs_typestore, make_qos
from iocs_bringup.processes import ros_environment

PERIOD_NS = 20_000_000
COUNT = 100


@pytest.fixture
def bag(tmp_path):
    """100 poses every 20 ms (with a 300 ms pause after the 50th) and one latched note."""
    store = iocs_typestore()
    pose_t = store.types['geometry_msgs/msg/PoseStamped']
    writer = BagWriter(tmp_path / 'bag', typestore=store)
    writer.add_topic('/probe/pose', 'geometry_msgs/msg/PoseStamped', [make_qos(True, False, 10)])
    writer.add_topic('/probe/note', 'std_msgs/msg/String', [make_qos(True, True, 1)])
    writer.add_topic('/probe/other', 'std_msgs/msg/String', [make_qos(True, False, 10)])
    string = store.types['std_msgs/msg/String']
    t0 = 1_000_000_000_000
    writer.write('/probe/note', t0, store.serialize_cdr(string('hello'), 'std_msgs/msg/String'))
    times = []
    t = t0
    for k in range(COUNT):
        t += PERIOD_NS + (300_000_000 if k == 50 else 0)
        msg = pose_t(store.types['std_msgs/msg/Header'](store.types['builtin_interfaces/msg/Time'](0, k), str(k)),
                     store.types['geometry_msgs/msg/Pose'](store.types['geometry_msgs/msg/Point'](k * 0.01, 0.0, 0.0),
                                                          store.types['geometry_msgs/msg/Quaternion'](0, 0, 0, 1)))
        writer.write('/probe/pose', t, store.serialize_cdr(msg, 'geometry_msgs/msg/PoseStamped'))
        writer.write('/probe/other', t, store.serialize_cdr(string('x'), 'std_msgs/msg/String'))
        times.append(t)
    writer.close()
    return tmp_path / 'bag', np.array(times)


def listen(domain_id, argv, spawn, seconds):
    """Run `iocs replay ARGV` and collect what it publishes; returns poses with arrival times."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node('listener', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    got, notes, others = [], [], []
    node.create_subscription(PoseStamped, '/probe/pose', lambda m: got.append((time.monotonic(), m)),
                             QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(String, '/probe/other', lambda m: others.append(m), 10)
    try:
        proc = subprocess.Popen([sys.executable, '-m', 'iocs_bringup.cli', 'replay', *argv, '--domain-id',
                                 str(domain_id), '--delay', '1.0'], env=ros_environment(domain_id),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        spawn.append(proc)
        end = time.monotonic() + seconds
        late = None
        while time.monotonic() < end and proc.poll() is None and (len(got) < COUNT or (late and not notes)):
            executor.spin_once(timeout_sec=0.002)
            if late is None and len(got) >= 10:
                # A subscriber that joins after the note was sent still gets it (transient local, as recorded).
                late = node.create_subscription(String, '/probe/note', lambda m: notes.append(m.data),
                                                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                                           durability=DurabilityPolicy.TRANSIENT_LOCAL))
        proc.wait(timeout=30)
        output = proc.stdout.read()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return got, notes, others, proc.returncode, output


def test_replay_keeps_timing_order_and_qos(bag, domain_id, spawn):
    path, times = bag
    got, notes, others, code, output = listen(domain_id, [str(path), '--topics', '/probe/pose', '/probe/note'],
                                              spawn, 8.0)
    assert code == 0, output
    assert [int(m.header.frame_id) for _, m in got] == list(range(COUNT))
    arrival = np.array([t for t, _ in got])
    recorded = (times - times[0]) / 1e9
    error = np.abs((arrival - arrival[0]) - recorded)
    # Stated tolerance: p95 <= 10 ms, worst <= 40 ms on a shared 2-core machine.
    assert np.percentile(error, 95) <= 0.010, np.percentile(error, 95)
    assert error.max() <= 0.040
    assert others == []  # not selected
    assert notes == ['hello']


def test_replay_rate_factor(bag, domain_id, spawn):
    path, times = bag
    got, _, _, code, output = listen(domain_id, [str(path), '--rate', '2.0', '--topics', '/probe/pose'], spawn, 8.0)
    assert code == 0, output
    span = got[-1][0] - got[0][0]
    assert span == pytest.approx((times[-1] - times[0]) / 1e9 / 2.0, abs=0.03)


def test_replay_refuses_unknown_topics(bag):
    path, _ = bag
    proc = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'replay', str(path), '--topics', '/nope'],
                          capture_output=True, text=True, timeout=60, env=ros_environment(1))
    assert proc.returncode == 2 and 'no such topics' in proc.stderr

"""iocs replay: a subscriber receives the recorded messages with their timing and QoS."""

import subprocess
import sys
import threading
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


class Output:
    """The lines a process prints, read on a thread (so that a test can wait for one)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._thread = threading.Thread(target=lambda: self.lines.extend(proc.stdout), daemon=True)
        self._thread.start()

    def has(self, text: str) -> bool:
        return any(text in line for line in self.lines)

    def text(self) -> str:
        self._thread.join(timeout=10)
        return ''.join(self.lines)


def listen(domain_id, argv, spawn, seconds):
    """Run `iocs replay ARGV --wait-for /probe/pose` and collect what it publishes; returns poses with
    their message infos (``source_timestamp``: sent, ``received_timestamp``: received, ns). The
    subscription is made only once the replay says that it waits for it: a replay that did not wait
    would have sent (and lost) its first messages by then."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node('listener', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    got, notes, others = [], [], []
    node.create_subscription(String, '/probe/other', lambda m: others.append(m), 10)
    try:
        proc = subprocess.Popen([sys.executable, '-m', 'iocs_bringup.cli', 'replay', *argv, '--domain-id',
                                 str(domain_id), '--wait-for', '/probe/pose'], env=ros_environment(domain_id),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        spawn.append(proc)
        output = Output(proc)
        startup = time.monotonic() + 120  # a generous bound on a start-up that blocks nothing else
        while not output.has('waiting for a subscriber on /probe/pose') and proc.poll() is None:
            assert time.monotonic() < startup, output.text()
            executor.spin_once(timeout_sec=0.05)
        # With the message info: when the replay sent each message and when DDS received it here.
        node.create_subscription(PoseStamped, '/probe/pose', lambda m, info: got.append((info, m)),
                                 QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE))
        end = time.monotonic() + seconds
        late = None
        while proc.poll() is None and (len(got) < COUNT or (late and not notes)):
            assert time.monotonic() < end, f'{len(got)} of {COUNT} messages; {output.text()}'
            executor.spin_once(timeout_sec=0.002)
            if late is None and len(got) >= 10:
                # A subscriber that joins after the note was sent still gets it (transient local, as recorded).
                late = node.create_subscription(String, '/probe/note', lambda m: notes.append(m.data),
                                                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                                           durability=DurabilityPolicy.TRANSIENT_LOCAL))
        while late is not None and not notes and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        proc.wait(timeout=60)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return got, notes, others, proc.returncode, output.text()


def test_replay_waits_for_its_subscriber_and_keeps_timing_order_and_qos(bag, domain_id, spawn):
    path, times = bag
    got, notes, others, code, output = listen(domain_id, [str(path), '--topics', '/probe/pose', '/probe/note'],
                                              spawn, 60.0)
    assert code == 0, output
    assert 'subscribers matched' in output
    assert [int(m.header.frame_id) for _, m in got] == list(range(COUNT))
    # The replay's timing is when it published each message (the DDS source timestamp, taken in the
    # replay's write); when this process received them depends on this process being scheduled too.
    recorded = (times - times[0]) / 1e9
    sent, received = (np.array([info[key] for info, _ in got]) / 1e9 for key in ('source_timestamp',
                                                                                 'received_timestamp'))
    error = np.abs((sent - sent[0]) - recorded)
    arrival_error = np.abs((received - received[0]) - recorded)
    figures = (f'sent: p95 {np.percentile(error, 95) * 1e3:.1f} ms, max {error.max() * 1e3:.1f} ms; received: '
               f'p95 {np.percentile(arrival_error, 95) * 1e3:.1f} ms, max {arrival_error.max() * 1e3:.1f} ms')
    print(figures)
    # Stated tolerance: p95 <= 10 ms, worst <= 40 ms on a shared 2-core machine.
    assert np.percentile(error, 95) <= 0.010, figures
    assert error.max() <= 0.040, figures
    assert others == []  # not selected
    assert notes == ['hello']


def test_replay_rate_factor(bag, domain_id, spawn):
    path, times = bag
    got, _, _, code, output = listen(domain_id, [str(path), '--rate', '2.0', '--topics', '/probe/pose'], spawn, 60.0)
    assert code == 0, output
    assert len(got) == COUNT
    span = (got[-1][0]['source_timestamp'] - got[0][0]['source_timestamp']) / 1e9
    assert span == pytest.approx((times[-1] - times[0]) / 1e9 / 2.0, abs=0.03)


def test_replay_gives_up_when_nobody_subscribes(bag, domain_id):
    path, _ = bag
    proc = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'replay', str(path), '--domain-id', str(domain_id),
                           '--wait-for', '/probe/pose', '--wait-timeout', '1'],
                          capture_output=True, text=True, timeout=120, env=ros_environment(domain_id))
    assert proc.returncode == 2, proc.stderr
    assert 'no subscriber matched on /probe/pose within 1 s: nothing was played' in proc.stderr


def test_replay_refuses_to_wait_for_a_topic_it_does_not_play(bag, domain_id):
    path, _ = bag
    proc = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'replay', str(path), '--topics', '/probe/pose',
                           '--wait-for', '/probe/note'], capture_output=True, text=True, timeout=60,
                          env=ros_environment(domain_id))
    assert proc.returncode == 2 and "wait_for: ['/probe/note'] are not played" in proc.stderr


def test_replay_refuses_unknown_topics(bag, domain_id):
    path, _ = bag
    proc = subprocess.run([sys.executable, '-m', 'iocs_bringup.cli', 'replay', str(path), '--topics', '/nope'],
                          capture_output=True, text=True, timeout=60, env=ros_environment(domain_id))
    assert proc.returncode == 2 and 'no such topics' in proc.stderr

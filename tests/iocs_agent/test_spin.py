"""The node processes' executor choice and signal handling (iocs_agent.spin)."""

import signal

import pytest

from iocs_agent.spin import EXECUTORS, StopSignals, executor_kind, make_executor


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_signal_is_kept_until_check_raises_it(sig):
    before = signal.getsignal(sig)
    with StopSignals() as stop:
        signal.raise_signal(sig)  # the handler runs here, and must not raise
        assert stop() and stop.received == sig
        with pytest.raises(KeyboardInterrupt):
            stop.check()
    assert signal.getsignal(sig) is before


def test_check_does_nothing_without_a_signal():
    with StopSignals() as stop:
        stop.check()
        assert not stop()


def test_raise_at_once_raises_from_the_handler():
    with StopSignals(raise_at_once=True) as stop:
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
        assert stop.received == signal.SIGINT


def test_the_environment_overrides_the_nodes_choice_and_an_unknown_executor_is_refused():
    assert executor_kind({}) == 'single'
    assert executor_kind({}, default='events') == 'events'
    assert executor_kind({'IOCS_EXECUTOR': 'waitset'}, default='events') == 'waitset'
    with pytest.raises(ValueError, match='IOCS_EXECUTOR=.*must be one of'):
        executor_kind({'IOCS_EXECUTOR': 'fast'})


@pytest.mark.parametrize('kind', EXECUTORS)
def test_every_executor_serves_a_service_and_its_client(context, kind):
    """The orchestrator starts a run by a service call from its own executor: every kind must carry it."""
    from rclpy.node import Node
    from std_srvs.srv import Trigger

    node = Node('spin_test', context=context)
    try:
        node.create_service(Trigger, 'spin_test_start', lambda _req, res: setattr(res, 'success', True) or res)
        client = node.create_client(Trigger, 'spin_test_start')
        executor = make_executor(kind, context=context)
        executor.add_node(node)
        for _ in range(600):  # a hang guard of about a minute, not a time limit
            if client.service_is_ready():
                break
            executor.spin_once(timeout_sec=0.1)
        future = client.call_async(Trigger.Request())
        for _ in range(600):
            if future.done():
                break
            executor.spin_once(timeout_sec=0.1)
        assert future.done() and future.result().success
        executor.shutdown()
    finally:
        node.destroy_node()


@pytest.mark.parametrize('kind', ['events', 'single'])
def test_a_node_that_is_done_ends_its_process(kind):
    """run_nodes ends once a node's done() holds (the replay's way out), after its callbacks ran."""
    import subprocess
    import sys

    script = f'''
import itertools
from rclpy.node import Node
from iocs_agent.spin import run_nodes

class Counting(Node):
    def __init__(self):
        super().__init__('spin_done_test')
        self.ticks = itertools.count()
        self.count = 0
        self.create_timer(0.01, self.tick)

    def tick(self):
        self.count = next(self.ticks) + 1

    def done(self):
        return self.count >= 5

    def shutdown(self):
        print('count', self.count, flush=True)

raise SystemExit(run_nodes([Counting], 'spin-done-test', [], executor={kind!r}))
'''
    out = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.split()[-1]) >= 5


def test_a_flooded_events_executor_still_ends_on_sigterm():
    """Messages that arrive faster than they are handled must not keep the loop from seeing a signal
    (the events executor's spin_until_future_complete honours its timeout only when its queue is empty:
    a flooded node then never ended)."""
    import subprocess
    import sys

    script = '''
import os, signal, threading, time
from rclpy.node import Node
from std_msgs.msg import Int32
from iocs_agent.spin import run_nodes

class Flooded(Node):
    def __init__(self):
        super().__init__('spin_flood_test')
        self.pub = self.create_publisher(Int32, 'spin_flood_test', 1000)
        self.create_subscription(Int32, 'spin_flood_test', self.on_message, 1000)
        self.handled = 0
        threading.Thread(target=self.flood, daemon=True).start()

    def flood(self):
        while True:  # for ever: only the end of the process stops it
            try:
                self.pub.publish(Int32(data=1))
            except Exception:
                return
            time.sleep(0.0005)

    def on_message(self, _msg):
        self.handled += 1
        if self.handled == 20:
            os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.002)  # slower than the flood

    def shutdown(self):
        print('handled', self.handled, flush=True)

raise SystemExit(run_nodes([Flooded], 'spin-flood-test', [], executor='events'))
'''
    out = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.split()[-1]) >= 20

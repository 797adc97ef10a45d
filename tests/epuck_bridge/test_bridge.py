"""The bridge's command loop against emulated robots on ptys: watchdog, odometry, reconnect."""

import math
import time

import pytest

from epuck_bridge.bridge import BridgeCore
from epuck_bridge.client import EpuckClient, open_transport
from epuck_bridge.emulator import PtyRobot
from epuck_bridge.kinematics import EpuckGeometry

GEOMETRY = EpuckGeometry()


@pytest.fixture
def robot():
    r = PtyRobot('epuck1')
    yield r
    r.close()


def loop(core, seconds, period=0.02, until=None):
    end = time.monotonic() + seconds
    results = []
    while time.monotonic() < end:
        results.append((time.monotonic(), core.cycle()))
        if until and until(results[-1][1]):
            break
        time.sleep(period)
    return results


def test_twist_gives_the_step_rates_and_odometry_follows(robot):
    core = BridgeCore(lambda: EpuckClient(open_transport(robot.device)), GEOMETRY)
    core.set_command(0.05, 0.0)
    results = []
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        core.set_command(0.05, 0.0)  # a controller sending at 50 Hz
        results.append(core.cycle())
        time.sleep(0.02)
    assert all(r.link_up for r in results)
    assert results[-1].sent == (388, 388)
    travelled = results[-1].pose[0]
    truth = robot.pose()[0]
    assert travelled == pytest.approx(truth, abs=0.005)  # odometry from the counters = the wheels
    assert 0.03 < truth < 0.06


def test_watchdog_stops_the_wheels_in_time(robot):
    core = BridgeCore(lambda: EpuckClient(open_transport(robot.device)), GEOMETRY, watchdog=0.25)
    core.set_command(0.1, 0.0)
    last_command = time.monotonic()
    results = loop(core, 1.0, until=lambda r: r.sent == (0, 0))
    stopped_at = results[-1][0]
    assert results[-1][1].sent == (0, 0) and results[-1][1].stale
    assert stopped_at - last_command <= 0.3
    time.sleep(0.05)
    assert robot.emulator.wheel_rates() == (0.0, 0.0)


def test_reconnects_after_link_death(robot):
    core = BridgeCore(lambda: EpuckClient(open_transport(robot.device), reply_timeout=0.05), GEOMETRY,
                      backoff=(0.05, 0.2))
    assert core.cycle().link_up
    robot.kill_link()
    down = loop(core, 2.0, until=lambda r: not r.link_up)
    assert not down[-1][1].link_up and 'link dead' in down[-1][1].error
    robot.revive_link()
    up = loop(core, 3.0, until=lambda r: r.link_up)
    assert up[-1][1].link_up and core.errors >= 1


def test_non_finite_commands_are_refused(robot):
    core = BridgeCore(lambda: EpuckClient(open_transport(robot.device)), GEOMETRY)
    with pytest.raises(ValueError, match='non-finite'):
        core.set_command(math.nan, 0.0)
    with pytest.raises(ValueError, match='watchdog'):
        BridgeCore(lambda: None, GEOMETRY, watchdog=1.0)

"""The bridge's command loop: every link fault of the emulator in simulated time (both generations),
and the loop against emulated robots on real ptys."""

import math
import time

import pytest

from epuck_bridge.bridge import BridgeCore, run_loop
from epuck_bridge.client import EpuckClient, LinkError, open_transport
from epuck_bridge.emulator import (
    FAULTS,
    PHASES,
    EpuckEmulator,
    LinkedRobot,
    PtyRobot,
    Radio,
    SimClock,
    SimLink,
    run_fault,
)
from epuck_bridge.kinematics import EpuckGeometry, twist_to_steps

GEOMETRY = EpuckGeometry()
GENERATIONS = ['epuck1', 'epuck2']


def signed16(value):
    """e-puck2 keeps binary wheel rates unsigned (-300 reads 65236)."""
    return value - 65536 if value > 32767 else value


# -- every fault, in simulated time: the figures of issue 11 -----------------------------------

@pytest.mark.parametrize('generation', GENERATIONS)
@pytest.mark.parametrize('fault', list(FAULTS))
def test_under_every_fault_the_wheels_stop_in_time_and_never_restart_on_their_own(fault, generation):
    run = run_fault(fault, generation, seed=1)
    # Stopped at most 0.3 s after the last command (or after the link came back, if it was silent then).
    assert run.stop_delay() <= 0.3
    assert run.wheel_log[-1][1] == (0.0, 0.0)
    assert run.restarts() == 0
    assert run.stale_speeds() == []  # never a command older than the watchdog, nor garbage
    assert run.spurious_stops() == 0  # never a stop while a fresh command asked to move
    assert run.connects == 1  # a recovered exchange never reopened the link
    # The robot followed both phases: commands of each reached it.
    phase_a = {r for t, r in run.publishes if t < PHASES[0][0]}
    phase_b = {r for t, r in run.publishes if t >= PHASES[0][0]}
    executed = {(signed16(left), signed16(right)) for _, (left, right) in run.speed_log}
    assert executed & phase_a and executed & phase_b


@pytest.mark.parametrize('generation', GENERATIONS)
@pytest.mark.parametrize(('fault', 'round_trip'), [('clean', 0.002), ('latency', 0.062)])
def test_on_a_good_link_the_wheels_follow_the_latest_command_within_one_cycle(fault, round_trip, generation):
    run = run_fault(fault, generation, seed=2, command_rate=20.0)
    # After the start-up recovery: a command waits at most for the cycle in progress to end.
    assert max(run.follow_lags(start=0.2)) <= max(1 / 20.0, round_trip)


@pytest.mark.parametrize('generation', GENERATIONS)
def test_faults_repeat_for_a_seed(generation):
    a, b = run_fault('reply_loss', generation, seed=5), run_fault('reply_loss', generation, seed=5)
    assert a.speed_log == b.speed_log and a.wheel_log == b.wheel_log
    assert run_fault('reply_loss', generation, seed=6).speed_log != a.speed_log


# -- the core, piece by piece, in simulated time -----------------------------------------------

def sim_core(generation='epuck1', watchdog=0.25, proximity_every=0, **radio):
    clock = SimClock()
    robot = LinkedRobot(EpuckEmulator(generation), Radio(**radio), clock())
    links = []

    def connect():
        links.append(SimLink(robot, clock))
        return EpuckClient(links[-1], clock=clock)
    core = BridgeCore(connect, EpuckGeometry.of(generation), watchdog, period=0.05, clock=clock,
                      proximity_every=proximity_every)
    return core, robot, clock, links


def test_a_commands_age_counts_from_its_stamp():
    # Issue 11, fault 2: a command that waited somewhere is as old as its stamp says.
    core, robot, clock, _ = sim_core()
    clock.advance(1.0)
    core.set_command(0.05, 0.0, stamp=clock() - 0.3)
    assert core.cycle().sent == (0, 0) and core.cycle().stale
    core.set_command(0.05, 0.0, stamp=clock() - 0.1)
    result = core.cycle()
    assert result.sent == (388, 388) and not result.stale
    assert core.next_cycle_at() <= clock() + 0.15 + 1e-9  # the stop is due when it expires, not later


def test_an_older_command_never_replaces_a_newer_one():
    core, *_ = sim_core()
    core.set_command(0.1, 0.0, stamp=2.0)
    core.set_command(-0.1, 0.0, stamp=1.9)  # delivered late
    assert core.latest_command() == (0.1, 0.0, 2.0)


@pytest.mark.parametrize('generation', GENERATIONS)
def test_after_a_failed_exchange_the_next_bytes_carry_the_current_target(generation):
    core, robot, clock, links = sim_core(generation, latency=0.005)
    core.set_command(0.05, 0.0, stamp=clock())
    assert core.cycle().link_up
    robot.radio.mute = True
    core.set_command(0.05, 0.0, stamp=clock())
    assert not core.cycle().link_up  # no answer
    robot.radio.mute = False
    start = len(robot.received)
    clock.advance(clock() + 0.3)  # the command is stale now
    result = core.cycle()
    assert result.link_up and result.recovered and result.sent == (0, 0)
    assert bytes(robot.received[start:]).startswith(b'\x00' * 40 + b'\rD,0,0\r')
    assert robot.emulator.wheel_rates() == (0.0, 0.0) and len(links) == 1


def test_counters_that_jump_are_not_integrated():
    core, robot, clock, links = sim_core(latency=0.005)

    def drive(seconds):
        end = clock() + seconds
        run_loop(core, lambda dt: clock.advance(clock() + dt), lambda: clock() < end, lambda _r: None)
    for k in range(40):
        clock.at(k * 0.025, lambda: core.set_command(0.05, 0.0, stamp=clock()))
    drive(0.5)
    links[-1].reboot()  # the robot's counters start again from 0
    drive(0.5)
    truth = robot.emulator.travelled[0] / GEOMETRY.steps_per_metre
    assert 0.03 < core.pose[0] <= truth + 1e-3  # no jump back by the counters' reset
    assert core.errors >= 1 and len(links) == 1


def test_a_reply_read_late_is_not_a_jump():
    """A bridge descheduled on a loaded machine reads a reply 0.3 s late while the wheels turn at full
    speed: the counters moved far in little bridge time, but not more than the robot can turn."""
    core, robot, clock, links = sim_core(latency=0.005)
    core.set_command(0.12, 0.0, stamp=clock())
    assert core.cycle().link_up
    answered = core.client.command

    def late(*args, **kwargs):
        reply = answered(*args, **kwargs)
        clock.advance(clock() + 0.3)  # the reply sat in the buffer while the bridge waited for the CPU
        return reply
    core.client.command = late
    core.set_command(0.12, 0.0, stamp=clock())
    assert core.cycle().link_up
    core.client.command = answered
    core.set_command(0.12, 0.0, stamp=clock())
    result = core.cycle()
    assert result.link_up and not result.recovered and core.errors == 0, core.last_error
    truth = robot.emulator.travelled[0] / GEOMETRY.steps_per_metre
    assert core.pose[0] == pytest.approx(truth, abs=0.01)  # integrated, not dropped as a jump


def test_proximity_is_read_every_kth_exchange():
    core, robot, clock, _ = sim_core(proximity_every=3, latency=0.002)
    robot.set_proximity([0, 0, 0, 500, 0, 0, 0, 0])
    readings = []
    for _ in range(9):
        readings.append(core.cycle().proximity)
        clock.advance(clock() + 0.05)
    assert readings == [(0, 0, 0, 500, 0, 0, 0, 0), None, None] * 3


def test_a_failing_transport_closes_the_link_and_reconnects_with_backoff():
    clock = SimClock()
    robot = LinkedRobot(EpuckEmulator('epuck1'), Radio(), 0.0)
    attempts = []

    def connect():
        attempts.append(clock())
        if len(attempts) in (2, 3):
            raise LinkError('cannot open /dev/rfcomm0: robot off')
        return EpuckClient(SimLink(robot, clock), clock=clock)
    core = BridgeCore(connect, GEOMETRY, period=0.05, backoff=(0.25, 4.0), clock=clock)
    assert core.cycle().link_up
    core.client.transport.close()  # the device went away
    result = core.cycle()
    assert not result.link_up and not result.connected and 'closed' in result.error
    run_loop(core, lambda dt: clock.advance(clock() + dt), lambda: len(attempts) < 4, lambda _r: None)
    assert core.cycle().link_up
    assert [round(b - a, 2) for a, b in zip(attempts[1:], attempts[2:], strict=False)] == [0.5, 1.0]


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match='non-finite'):
        sim_core()[0].set_command(math.nan, 0.0)
    with pytest.raises(ValueError, match='watchdog'):
        BridgeCore(lambda: None, GEOMETRY, watchdog=1.0)
    with pytest.raises(ValueError, match='proximity_every'):
        BridgeCore(lambda: None, GEOMETRY, proximity_every=-1)


# -- on a real pty --------------------------------------------------------------------------

@pytest.fixture
def robot():
    r = PtyRobot('epuck1')
    yield r
    r.close()


def test_twist_gives_the_step_rates_and_odometry_follows(robot):
    core = BridgeCore(lambda: EpuckClient(open_transport(robot.device)), GEOMETRY, period=0.02)
    results = []
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        core.set_command(0.05, 0.0)  # a controller sending at 50 Hz
        results.append(core.cycle())
        time.sleep(0.02)
    assert all(r.link_up for r in results)
    assert results[-1].sent == (388, 388) == twist_to_steps(0.05, 0.0, GEOMETRY)
    travelled = results[-1].pose[0]
    truth = robot.pose()[0]
    assert travelled == pytest.approx(truth, abs=0.005)  # odometry from the counters = the wheels
    assert 0.03 < truth < 0.1


def test_a_dead_radio_link_is_recovered_without_reopening(robot):
    opened = []

    def connect():
        opened.append(1)
        return EpuckClient(open_transport(robot.device), reply_timeout=0.05)
    core = BridgeCore(connect, GEOMETRY)
    assert core.cycle().link_up
    robot.kill_link()
    down = core.cycle()
    assert not down.link_up and down.connected
    assert 'link dead' in core.cycle().error  # the recovery got no echo either
    robot.revive_link()
    deadline = time.monotonic() + 10.0
    while not core.cycle().link_up and time.monotonic() < deadline:
        pass
    assert core.client.synced and len(opened) == 1 and core.errors >= 2

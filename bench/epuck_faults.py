#!/usr/bin/env python3
"""The bridge under every link fault of the emulator, both e-puck generations (issue 11).

Per fault (``epuck_bridge.emulator.FAULTS``) and generation it prints:

* stop: from the last published command (or from the link's return, if it was silent then) to the
  wheels stopping for good [ms] (the limit is 300);
* publish -> wire: from a command's publication to the robot executing it [ms];
* lag: from a command's publication to the robot executing it or a newer one [ms] (how closely the
  wheels follow; inf for commands that never got through a silence);
* spurious stops (in real time, commands published less than 50 ms before a stop do not count:
  they cannot have reached the bridge), stale speeds (a rate no command younger than the watchdog
  asked for), restarts (stopped wheels set turning without a fresh command) and how often the link
  was reopened.

Three parts: ``sim`` runs BridgeCore against the emulator in simulated time (deterministic, many
seeds); ``real`` runs a bridge process (as the orchestrator starts it) against the emulator on a pty, commands
published over DDS at 50 Hz by a node of the benchmark (so publish -> wire includes DDS, the bridge's
executor and its worker's wake-up);
``deadman`` SIGKILLs a bridge process on a pty while its robot turns, notices the death by polling,
and times ``deadman.stop_robot``.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from epuck_bridge.emulator import FAULTS, PHASES, FaultRun, PtyRobot, command_schedule, run_fault
from epuck_bridge.kinematics import EpuckGeometry, twist_to_steps

GENERATIONS = ('epuck1', 'epuck2')


def spread(values: list[float]) -> str:
    """p50 / p90 / max [ms]."""
    finite = np.array([v for v in values if math.isfinite(v)]) * 1e3
    lost = len(values) - len(finite)
    if not len(finite):
        return '     -'
    text = f'{np.percentile(finite, 50):5.0f} / {np.percentile(finite, 90):4.0f} / {finite.max():4.0f}'
    return text + (f' ({lost} never)' if lost else '')


def report(name: str, generation: str, runs: list[FaultRun], reopens: int, delivery: float = 0.0) -> None:
    stops = [r.stop_delay() for r in runs]
    wire = [x for r in runs for x in r.wire_latencies()]
    lags = [x for r in runs for x in r.follow_lags(start=0.2)]
    print(f'{name:20s} {generation}  stop {spread(stops)}   publish->wire {spread(wire)}   lag {spread(lags)}   '
          f'spurious {sum(r.spurious_stops(margin=0.02, delivery=delivery) for r in runs)} '
          f'stale {sum(len(r.stale_speeds(margin=0.01)) for r in runs)} '
          f'restarts {sum(r.restarts(margin=0.01) for r in runs)} reopens {reopens}')


def simulated(seeds: int, command_rate: float) -> None:
    print(f'\n== simulated time: BridgeCore + emulator, {seeds} seeds per row, command_rate {command_rate:g} Hz, '
          'watchdog 0.25 s; times p50 / p90 / max [ms]')
    for name in FAULTS:
        for generation in GENERATIONS:
            runs = [run_fault(name, generation, seed, command_rate=command_rate) for seed in range(seeds)]
            report(name, generation, runs, sum(r.connects - 1 for r in runs))


# -- real time: the node over DDS, the robot on a pty ------------------------------------------

_PTY_FAULTS = {  # what each fault is on the pty robot: constructor settings and timed actions
    'clean': ({}, ()),
    'latency': ({'latency': 0.03, 'jitter': 0.03}, ()),
    'late_replies': ({'latency': 0.005, 'spike_probability': 0.15}, ()),
    'reply_loss': ({'latency': 0.005, 'reply_drop_probability': 0.02}, ()),
    'mute': ({'latency': 0.005}, ((0.5, 'set_mute', True),)),
    'silence': ({'latency': 0.005}, ((0.3, 'kill_link'), (1.3, 'revive_link'))),
    'silence_across_stop': ({'latency': 0.005}, ((1.7, 'kill_link'), (2.7, 'revive_link'))),
    'reboot': ({'latency': 0.005}, ((1.2, 'reboot'),)),
}
_TRIAL = 3.3  # s: the phases (2 s), then time for the stop, the silence's end and a recovery
_DELIVERY = 0.05  # s: a stop this soon after a command was published is not spurious (DDS, executor)


def _bridge_process(device: str, generation: str, command_rate: float, env: dict[str, str],
                    log=subprocess.DEVNULL) -> subprocess.Popen:
    """A bridge process for /agent_0, as the orchestrator starts it."""
    from iocs_agent import names

    return subprocess.Popen([sys.executable, '-m', 'epuck_bridge.node', '--ros-args', '-r',
                             f'__ns:={names.agent_namespace(0)}', '-p', f'device:={device}',
                             '-p', f'generation:={generation}', '-p', f'command_rate:={command_rate}'],
                            env=env, stdout=log, stderr=subprocess.STDOUT)


def _end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    proc.wait()


def real_time(trials: int, command_rate: float, domain_id: int) -> None:
    import tempfile

    import rclpy
    from geometry_msgs.msg import Twist

    from iocs_agent import names, qos

    print(f'\n== real time: a bridge process over DDS + emulator on a pty, {trials} trials per row, '
          f'command_rate {command_rate:g} Hz, commands at 50 Hz; times p50 / p90 / max [ms]; '
          f'load average {os.getloadavg()[0]:.1f} at the start')
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    driver = rclpy.create_node('bench_driver', context=context)
    pub = driver.create_publisher(Twist, names.cmd_topic(0), qos.command_qos('free'))
    try:
        for name, (settings, actions) in _PTY_FAULTS.items():
            for generation in GENERATIONS:
                robot = PtyRobot(generation, seed=1, baud=115200, **settings)
                with tempfile.TemporaryFile() as log:
                    proc = _bridge_process(robot.device, generation, command_rate, env, log)
                    try:
                        _warm_up(robot, pub, Twist)
                        runs = [_trial(robot, pub, Twist, actions, generation) for _ in range(trials)]
                    finally:
                        _end(proc)
                        robot.close()
                    log.seek(0)
                    reopens = log.read().decode(errors='replace').count(' down: ')
                report(name, generation, runs, reopens, delivery=_DELIVERY)
        print(f'load average {os.getloadavg()[0]:.1f} at the end')
    finally:
        driver.destroy_node()
        rclpy.try_shutdown(context=context)


def _warm_up(robot: PtyRobot, pub, twist_type) -> None:
    """Until a command of ours has reached the robot: DDS matched both ways (the first messages after
    a match can be lost), the bridge up."""
    crawl = twist_type()
    crawl.linear.x = 0.001  # 8 steps/s
    while not any(rates == (8, 8) for _, rates in robot.speed_log):
        pub.publish(crawl)
        time.sleep(0.02)


def _trial(robot: PtyRobot, pub, twist_type, actions, generation: str) -> FaultRun:
    geometry = EpuckGeometry.of(generation)
    schedule = command_schedule(geometry)
    robot.revive_link()
    robot.set_mute(False)
    # Start from a stopped robot, so that every trial measures its own stop.
    deadline = time.monotonic() + 2.0
    while robot.wheel_rates() != (0.0, 0.0) and time.monotonic() < deadline:
        time.sleep(0.02)
    start = time.monotonic()
    log_from = (len(robot.wheel_log) - 1, len(robot.speed_log))
    timers = [threading.Timer(at, getattr(robot, action), args) for at, action, *args in actions]
    for timer in timers:
        timer.start()
    publishes = []
    for t, v, omega in schedule:
        time.sleep(max(0.0, start + t - time.monotonic()))
        msg = twist_type()
        msg.linear.x, msg.angular.z = v, omega
        publishes.append((time.monotonic() - start, twist_to_steps(v, omega, geometry)))
        pub.publish(msg)
    time.sleep(max(0.0, start + _TRIAL - time.monotonic()))
    for timer in timers:
        timer.cancel()
    wheel_log = [(t - start, rates) for t, rates in robot.wheel_log[log_from[0]:]]
    speed_log = [(t - start, rates) for t, rates in robot.speed_log[log_from[1]:]]
    link_back = max((at for at, action, *_ in actions if action == 'revive_link'), default=0.0)
    return FaultRun(publishes, wheel_log, speed_log, 0.25, link_back)


# -- dead man ----------------------------------------------------------------------------------

def dead_man(trials: int, domain_id: int) -> None:
    import rclpy
    from geometry_msgs.msg import Twist

    from epuck_bridge.deadman import stop_robot
    from iocs_agent import names, qos

    print(f'\n== dead man: bridge process SIGKILLed while its robot turns, the owner polls it every 10 ms, '
          f'then deadman.stop_robot; {trials} trials per row [ms]; load average {os.getloadavg()[0]:.1f}')
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node('bench_deadman', context=context)
    pub = node.create_publisher(Twist, names.cmd_topic(0), qos.command_qos('free'))
    msg = Twist()
    msg.linear.x, msg.angular.z = 0.06, 0.5
    try:
        for generation in GENERATIONS:
            noticed, stopping, total = [], [], []
            for _ in range(trials):
                robot = PtyRobot(generation)
                proc = _bridge_process(robot.device, generation, 20.0, env)
                try:
                    while robot.wheel_rates()[0] == 0.0:
                        pub.publish(msg)
                        time.sleep(0.02)
                    for _ in range(25):  # half a second of normal driving
                        pub.publish(msg)
                        time.sleep(0.02)
                    killed = time.monotonic()
                    proc.send_signal(signal.SIGKILL)
                    while proc.poll() is None:
                        time.sleep(0.01)
                    seen = time.monotonic()
                    stop_robot(robot.device)
                    done = time.monotonic()
                    stopped = robot.wheel_log[-1][0] if robot.wheel_log[-1][1] == (0.0, 0.0) else math.inf
                    noticed.append(seen - killed)
                    stopping.append(done - seen)
                    total.append(stopped - killed)
                finally:
                    _end(proc)
                    robot.close()
            print(f'{generation}  kill -> noticed {spread(noticed)}   stop_robot {spread(stopping)}   '
                  f'kill -> wheels stopped {spread(total)}')
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--parts', nargs='+', default=['sim', 'real', 'deadman'], choices=['sim', 'real', 'deadman'])
    parser.add_argument('--seeds', type=int, default=30, help='simulated runs per fault and generation')
    parser.add_argument('--trials', type=int, default=3, help='real-time runs per fault and generation')
    parser.add_argument('--command-rate', type=float, default=20.0, help="the bridge's command_rate [Hz]")
    args = parser.parse_args()
    print(f'fault runs: commands {PHASES} (s, m/s, rad/s) at 50 Hz, then none; figures from a shared, '
          'loaded machine')
    if 'sim' in args.parts:
        simulated(args.seeds, args.command_rate)
    if {'real', 'deadman'} & set(args.parts):
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'  # before any participant exists
        from iocs_bringup.processes import claim_domain
        with claim_domain() as claim:
            if 'real' in args.parts:
                real_time(args.trials, args.command_rate, claim.domain_id)
            if 'deadman' in args.parts:
                dead_man(args.trials, claim.domain_id)


if __name__ == '__main__':
    main()

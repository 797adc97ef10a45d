"""`--hardware epuck`: the real-robot path, with the radio replaced by ptys and the camera by a node of
the test that publishes what the emulated wheels did: as poses (an external camera) or as rendered
frames for the vision node the orchestrator starts."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from conftest import SCENARIOS, processes_mentioning, spinning_in_background
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from epuck_bridge.config import HardwareError, load_hardware
from epuck_bridge.emulator import PtyRobot
from iocs_agent import names, qos
from iocs_agent.conversions import pose_to_msg
from iocs_agent.scenario import load_scenario
from iocs_bringup.bagread import extract_run, read_bag
from iocs_bringup.orchestrator import run
from iocs_vision.node import RenderedCameraNode


def test_real_robot_path_converges_with_an_external_camera(tmp_path, domain_id):
    sc = load_scenario(SCENARIOS / 'epuck_static.yaml')
    robots = [PtyRobot('epuck1', latency=0.003, pose=tuple(p)) for p in sc.initial.draw(4)]
    hardware = tmp_path / 'epuck.yaml'
    hardware.write_text(yaml.safe_dump({'generation': 'epuck1', 'command_rate': 50, 'robots': [
        {'agent': i, 'device': r.device} for i, r in enumerate(robots)]}))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    camera = rclpy.create_node('test_camera', context=context)
    pubs = [camera.create_publisher(PoseStamped, names.pose_topic(i), 10) for i in range(4)]

    def frame() -> None:  # one stamp per frame, as a camera gives
        stamp = camera.get_clock().now().nanoseconds
        for pub, r in zip(pubs, robots, strict=True):
            pub.publish(pose_to_msg(r.pose(), stamp))
    camera.create_timer(0.02, frame)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(camera)
    try:
        with spinning_in_background(executor):
            result = run(SCENARIOS / 'epuck_static.yaml', output_dir=tmp_path / 'runs', domain_id=domain_id,
                         hardware='epuck', hardware_file=hardware, camera_file='external', progress=lambda _line: None)
    finally:
        executor.shutdown()
        camera.destroy_node()
        rclpy.try_shutdown(context=context)
        for r in robots:
            r.close()
    assert result.reason == 'converged', result.reason
    assert processes_mentioning(result.run_dir) == []
    # The bridges stopped the wheels when the run ended.
    assert all(r.emulator.wheel_rates() == (0.0, 0.0) for r in robots)


def test_real_robot_path_with_the_vision_node_as_pose_source(tmp_path, domain_id):
    """The orchestrator starts the vision node from a camera file; the test's 'webcam' renders frames of
    what the emulated wheels did, so the loop is camera -> vision -> agents -> bridges -> ptys -> robots."""
    sc = load_scenario(SCENARIOS / 'epuck_static.yaml')
    robots = [PtyRobot('epuck1', latency=0.003, pose=tuple(p)) for p in sc.initial.draw(4, min_separation=0.1)]
    hardware = tmp_path / 'epuck.yaml'
    hardware.write_text(yaml.safe_dump({'generation': 'epuck1', 'command_rate': 50, 'robots': [
        {'agent': i, 'device': r.device} for i, r in enumerate(robots)]}))
    camera_file = tmp_path / 'camera.yaml'
    camera_file.write_text(yaml.safe_dump({'source': 'topic', 'view_margin': 0.15}))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    webcam = RenderedCameraNode(context=context, parameter_overrides=[
        Parameter('scenario_file', value=str(SCENARIOS / 'epuck_static.yaml')), Parameter('view_margin', value=0.15)])
    truth = rclpy.create_node('test_truth', context=context)
    pubs = [truth.create_publisher(PoseStamped, names.truth_topic(i), qos.publisher_qos('free')) for i in range(4)]

    def publish_truth() -> None:
        stamp = truth.get_clock().now().nanoseconds  # one stamp per frame: the camera draws complete frames
        for pub, r in zip(pubs, robots, strict=True):
            pub.publish(pose_to_msg(r.pose(), stamp))
    truth.create_timer(0.02, publish_truth)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(webcam)
    executor.add_node(truth)
    start = [r.pose() for r in robots]
    try:
        with spinning_in_background(executor):
            result = run(SCENARIOS / 'epuck_static.yaml', ['run.max_ticks=200'], output_dir=tmp_path / 'runs',
                         domain_id=domain_id, hardware='epuck', hardware_file=hardware, camera_file=camera_file,
                         progress=lambda _line: None)
    finally:
        executor.shutdown()
        webcam.destroy_node()
        truth.destroy_node()
        rclpy.try_shutdown(context=context)
        for r in robots:
            r.close()
    assert processes_mentioning(result.run_dir) == []
    assert result.reason == 'max_ticks', result.reason  # 4 s of a 30 s formation: the wiring, not convergence
    assert 'orb detector for 4 agents' in (Path(result.run_dir) / 'logs' / 'vision.log').read_text()
    data = extract_run(read_bag(result.bag_path))
    # The vision node's poses of the robots (ticks are wall time; the test's 50 Hz frame timer shares
    # the GIL with the orchestrator, so some ticks have no frame): where the robots stood at the start.
    complete = np.flatnonzero(np.isfinite(data.poses[..., 0]).all(axis=1))
    assert len(complete) >= 10  # how many depends on the load; that the loop closes does not
    first = data.poses[complete[0]]
    assert np.hypot(*(first[:, :2] - np.array(start)[:, :2]).T).max() < 0.004
    moved = [np.hypot(*(r.pose()[:2] - p[:2])) for r, p in zip(robots, start, strict=True)]
    assert max(moved) > 0.02  # the agents drove the emulated wheels on what the camera saw
    assert all(r.emulator.wheel_rates() == (0.0, 0.0) for r in robots)


@pytest.mark.parametrize(('change', 'message'), [
    (lambda h: h['robots'].pop(), 'every agent'),
    (lambda h: h.__setitem__('watchdog', 1.0), 'watchdog'),
    (lambda h: h['robots'][0].pop('device'), r'robots\[0\].device: missing'),
    (lambda h: h.__setitem__('colour', 1), 'colour: unknown key'),
])
def test_bad_hardware_files_are_refused(tmp_path, change, message):
    raw = yaml.safe_load((SCENARIOS.parent / 'hardware' / 'epuck.yaml').read_text())
    change(raw)
    path = tmp_path / 'hw.yaml'
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(HardwareError, match=message):
        load_hardware(path, 4)


def test_fleet_mode_drives_every_robot_from_one_process(tmp_path, domain_id):
    from geometry_msgs.msg import Twist

    from epuck_bridge.node import fleet_nodes
    robots = [PtyRobot('epuck1') for _ in range(3)]
    hardware = tmp_path / 'epuck.yaml'
    hardware.write_text(yaml.safe_dump({'command_rate': 50, 'robots': [
        {'agent': i, 'device': r.device} for i, r in enumerate(robots)]}))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    nodes = fleet_nodes(str(hardware), 3, context=context, command_publishers='/driver')
    driver = rclpy.create_node('driver', context=context)
    pubs = [driver.create_publisher(Twist, f'/agent_{i}/cmd_vel', 10) for i in range(3)]
    executor = SingleThreadedExecutor(context=context)
    for node in [*nodes, driver]:
        executor.add_node(node)
    try:
        expected = [155, 311, 466]  # 0.02 m/s = 155 steps/s
        # Until every robot has its own command and has moved: a link may take a second to come up
        # on a loaded machine (a fixed 1 s window once left robot 1 standing). A spin returns as soon as the
        # commands published before it are taken (a few ms): 3000 spins once ended before two links were up.
        for _ in range(30000):
            if [r.emulator.commanded[0] for r in robots] == expected and all(r.pose()[0] > 0 for r in robots):
                break
            for i, pub in enumerate(pubs):
                msg = Twist()
                msg.linear.x = 0.02 * (i + 1)
                pub.publish(msg)
            executor.spin_once(timeout_sec=0.02)
        assert [r.emulator.commanded[0] for r in robots] == expected
        assert all(r.pose()[0] > 0 for r in robots), [r.pose() for r in robots]
    finally:
        for node in nodes:
            node.shutdown()
            node.destroy_node()
        driver.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        for r in robots:
            r.close()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_the_fleet_process_ends_cleanly_on_a_signal_and_stops_its_robots(tmp_path, domain_id, spawn, sig):
    robot = PtyRobot('epuck1')
    try:
        hardware = tmp_path / 'epuck.yaml'
        hardware.write_text(yaml.safe_dump({'command_rate': 50, 'robots': [{'agent': 0, 'device': robot.device}]}))
        proc = subprocess.Popen([sys.executable, '-m', 'epuck_bridge.node', '--fleet', str(hardware), '--agents', '1'],
                                env={**os.environ, 'ROS_DOMAIN_ID': str(domain_id)}, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        spawn.append(proc)
        assert proc.stderr is not None
        for line in proc.stderr:
            if 'link to' in line and 'up' in line:
                break
        robot.emulator.commanded = [300, 300]  # as if a command had set the wheels turning
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 0, stderr
        assert 'Traceback' not in stderr, stderr
        assert robot.emulator.commanded == [0, 0]  # stopped: no command came, and shutdown() stops them too
    finally:
        robot.close()

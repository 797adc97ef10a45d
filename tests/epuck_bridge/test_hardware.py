"""`--hardware epuck`: the real-robot path, with the radio replaced by ptys and the camera by a
node of the test that publishes what the emulated wheels did."""

import threading
import time

import pytest
import rclpy
import yaml
from conftest import SCENARIOS, processes_mentioning
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor

from epuck_bridge.config import HardwareError, load_hardware
from epuck_bridge.emulator import PtyRobot
from iocs_agent import topics
from iocs_agent.conversions import pose_to_msg
from iocs_agent.scenario import load_scenario
from iocs_bringup.orchestrator import run


def test_real_robot_path_converges_with_an_external_camera(tmp_path, domain_id):
    sc = load_scenario(SCENARIOS / 'epuck_static.yaml')
    robots = [PtyRobot('epuck1', latency=0.003, pose=tuple(p)) for p in sc.initial.draw(4)]
    hardware = tmp_path / 'epuck.yaml'
    hardware.write_text(yaml.safe_dump({'generation': 'epuck1', 'command_rate': 50, 'robots': [
        {'agent': i, 'device': r.device} for i, r in enumerate(robots)]}))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    camera = rclpy.create_node('test_camera', context=context)
    pubs = [camera.create_publisher(PoseStamped, topics.pose_topic(i), 10) for i in range(4)]
    camera.create_timer(0.02, lambda: [pub.publish(pose_to_msg(r.pose(), camera.get_clock().now().nanoseconds))
                                       for pub, r in zip(pubs, robots, strict=True)])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(camera)
    spinning = threading.Event()

    def spin() -> None:
        while not spinning.is_set():
            executor.spin_once(timeout_sec=0.01)

    spinner = threading.Thread(target=spin, daemon=True)
    try:
        spinner.start()
        result = run(SCENARIOS / 'epuck_static.yaml', output_dir=tmp_path / 'runs', domain_id=domain_id,
                     hardware='epuck', hardware_file=hardware, progress=lambda _line: None)
    finally:
        spinning.set()
        spinner.join(timeout=5)
        executor.shutdown()
        camera.destroy_node()
        rclpy.try_shutdown(context=context)
        for r in robots:
            r.close()
    assert result.reason == 'converged', result.reason
    assert processes_mentioning(result.run_dir) == []
    # The bridges stopped the wheels when the run ended.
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
    nodes = fleet_nodes(str(hardware), 3, context=context)
    driver = rclpy.create_node('driver', context=context)
    pubs = [driver.create_publisher(Twist, f'/agent_{i}/cmd_vel', 10) for i in range(3)]
    executor = SingleThreadedExecutor(context=context)
    for node in [*nodes, driver]:
        executor.add_node(node)
    try:
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            for i, pub in enumerate(pubs):
                msg = Twist()
                msg.linear.x = 0.02 * (i + 1)
                pub.publish(msg)
            executor.spin_once(timeout_sec=0.02)
        moved = [r.pose()[0] for r in robots]
        assert 0 < moved[0] < moved[1] < moved[2]
        assert [r.emulator.commanded[0] for r in robots] == [155, 311, 466]  # 0.02 m/s = 155 steps/s
    finally:
        for node in nodes:
            node.shutdown()
            node.destroy_node()
        driver.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        for r in robots:
            r.close()

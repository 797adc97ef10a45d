"""A run you can trust: strangers on the run's domain, stalled processes and missing hardware end the
run with the real reason, never with a wrong CONVERGED, and never by waiting for the wall timeout."""

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import yaml
from conftest import NEVER_BOX_PX, REPO, SCENARIOS, processes_mentioning

from iocs_bringup.orchestrator import run
from iocs_bringup.processes import ros_environment

ATTACKER = textwrap.dedent('''
    import sys, time
    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from iocs_agent.conversions import formation_to_msg, pose_to_msg, state_to_msg
    from iocs_agent.formation import Formation, Phase
    from iocs_agent.runtime import StateOut
    from iocs_msgs.msg import AgentState, FormationGoal
    import numpy as np
    kind = sys.argv[1]
    rclpy.init()
    node = rclpy.create_node('intruder')
    desired = np.array([[0.8, 0.9], [0.5, 0.6], [0.8, 0.3], [1.1, 0.6]])
    if kind == 'goal':
        pub = node.create_publisher(FormationGoal, '/formation_goal', 1)
        goal = formation_to_msg(Formation(4, ((1, 0), (2, 1), (2, 0), (3, 2), (3, 1)), (Phase(0, desired + 0.36),)),
                                0.02, 0)
        make = lambda: [(pub, goal)]
    elif kind == 'cmd_vel':
        pub = node.create_publisher(Twist, '/agent_2/cmd_vel', 5)
        twist = Twist()
        twist.linear.x = 0.5
        make = lambda: [(pub, twist)]
    elif kind == 'poses':
        pubs = [node.create_publisher(PoseStamped, f'/agent_{i}/pose', 5) for i in range(4)]
        make = lambda: [(p, pose_to_msg([*d, 0.0], node.get_clock().now().nanoseconds))
                        for p, d in zip(pubs, desired)]
    elif kind == 'state':
        pub = node.create_publisher(AgentState, '/agent_1/state', 5)
        out = StateOut(0, 0, np.array([0.9, 0.2]), 0.0, np.zeros(2), np.zeros(2))
        make = lambda: [(pub, state_to_msg(1, out))]
    print('up', flush=True)
    while True:
        for pub, msg in make():
            pub.publish(msg)
        rclpy.spin_once(node, timeout_sec=0.02)
''')


def free_run_in_thread(tmp_path, domain_id, lines, extra=()):
    box = {}

    def target():
        box['result'] = run(SCENARIOS / 'paper_static.yaml', ['run.mode=free', 'run.wall_timeout=120', *extra],
                            output_dir=tmp_path, domain_id=domain_id, progress=lines.append)
    thread = threading.Thread(target=target)
    thread.start()
    return thread, box


def wait_for(lines, text, thread):
    while thread.is_alive() and not any(text in line for line in lines):
        time.sleep(0.05)


@pytest.mark.parametrize('kind,topic', [('goal', '/formation_goal'), ('cmd_vel', '/agent_2/cmd_vel'),
                                        ('poses', '/agent_'), ('state', '/agent_1/state')])
def test_a_stranger_publishing_on_the_runs_topics_stops_the_run_with_its_name(kind, topic, tmp_path, domain_id,
                                                                               spawn):
    attacker = subprocess.Popen([sys.executable, '-c', ATTACKER, kind], env=ros_environment(domain_id),
                                stdout=subprocess.PIPE, text=True)
    spawn.append(attacker)
    assert attacker.stdout.readline().strip() == 'up'  # publishing before and during the run
    lines: list[str] = []
    thread, box = free_run_in_thread(tmp_path, domain_id, lines)
    thread.join()
    result = box['result']
    assert result.reason.startswith('error: unexpected publisher /intruder'), (result.reason, lines[-5:])
    assert topic in result.reason
    assert not result.converged and result.exit_code == 2
    assert processes_mentioning(result.run_dir) == []


def test_a_second_run_on_the_same_domain_is_refused_and_the_first_goes_on(tmp_path, domain_id, spawn):
    def cli_run(out):
        return [sys.executable, '-m', 'iocs_bringup.cli', 'run', 'paper_static', '--domain-id', str(domain_id),
                '--output', str(out), '--mode', 'free', '--set', 'run.wall_timeout=120']
    first = subprocess.Popen(cli_run(tmp_path / 'a'), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    spawn.append(first)
    for line in first.stderr:
        if ': tick ' in line:
            break
    second = subprocess.run(cli_run(tmp_path / 'b'), capture_output=True, text=True, timeout=120)
    assert second.returncode == 2, second.stderr
    assert f'ROS_DOMAIN_ID {domain_id} is in use by another iocs run' in second.stderr
    stdout, _ = first.communicate(timeout=300)
    assert first.returncode == 0 and 'CONVERGED (converged)' in stdout, stdout


def test_a_stopped_agent_stalls_a_lockstep_run_which_ends_with_the_reason(tmp_path, domain_id):
    lines: list[str] = []
    box = {}

    def target():
        box['result'] = run(SCENARIOS / 'paper_static.yaml', ['run.wall_timeout=120', 'run.max_ticks=100000',
                                                             f'run.convergence_box={NEVER_BOX_PX}'],
                            output_dir=tmp_path, domain_id=domain_id, progress=lines.append)
    thread = threading.Thread(target=target)
    thread.start()
    wait_for(lines, ': tick ', thread)
    (run_dir,) = tmp_path.iterdir()
    pids = processes_mentioning(str(run_dir))
    agent = [pid for pid in pids if '__ns:=/agent_1' in Path(f'/proc/{pid}/cmdline').read_text().replace('\0', ' ')]
    os.kill(agent[0], signal.SIGSTOP)
    try:
        thread.join()
    finally:
        with contextlib.suppress(ProcessLookupError):  # ended by the run's teardown
            os.kill(agent[0], signal.SIGCONT)
    result = box['result']
    assert result.reason.startswith('stalled: no tick for 5 s in lock-step'), result.reason
    assert result.exit_code == 1 and not result.converged
    assert processes_mentioning(result.run_dir) == []


def test_a_stopped_camera_ends_a_camera_run_naming_the_robots_without_poses(tmp_path, domain_id):
    lines: list[str] = []
    box = {}

    def target():
        box['result'] = run(SCENARIOS / 'paper_static.yaml', ['run.wall_timeout=120', 'run.max_ticks=100000',
                                                             f'run.convergence_box={NEVER_BOX_PX}'],
                            output_dir=tmp_path, domain_id=domain_id, camera=True, progress=lines.append)
    thread = threading.Thread(target=target)
    thread.start()
    wait_for(lines, ': tick ', thread)
    (run_dir,) = tmp_path.iterdir()
    vision = [pid for pid in processes_mentioning(str(run_dir))
              if 'iocs_vision.node' in Path(f'/proc/{pid}/cmdline').read_text().replace('\0', ' ')]
    os.kill(vision[0], signal.SIGSTOP)
    try:
        thread.join()
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(vision[0], signal.SIGCONT)
    result = box['result']
    assert result.reason.startswith('stalled: agent(s) 0, 1, 2, 3 had no pose for 5 s'), result.reason
    assert "camera's view" in result.reason and not result.converged


def test_missing_hardware_shows_the_real_cause_at_once(tmp_path, domain_id):
    hardware = tmp_path / 'epuck.yaml'
    hardware.write_text(yaml.safe_dump({'generation': 'epuck1', 'robots': [
        {'agent': i, 'device': f'/dev/iocs-test-no-such-rfcomm{i}'} for i in range(4)]}))
    lines: list[str] = []
    result = run(SCENARIOS / 'epuck_static.yaml', output_dir=tmp_path / 'runs', domain_id=domain_id,
                 hardware='epuck', hardware_file=hardware, camera_file='external', startup_timeout=30,
                 progress=lines.append)
    assert result.reason.startswith('error: not up after 30 s') and 'no pose publisher on' in result.reason, \
        result.reason
    shown = '\n'.join(lines)
    assert 'bridge_0: ' in shown and 'cannot open /dev/iocs-test-no-such-rfcomm0' in shown, shown


def test_sigint_ends_a_run_started_as_a_background_job(tmp_path, domain_id):
    """A script's background job inherits SIGINT as ignored; iocs handles SIGINT itself."""
    script = (f'{sys.executable} -m iocs_bringup.cli run paper_static --output {tmp_path} --domain-id {domain_id} '
              f'--set control.iocs=false --set run.max_ticks=100000 > {tmp_path}/out.txt 2> {tmp_path}/err.txt '
              '& pid=$! ; echo $pid ; wait $pid')
    shell = subprocess.Popen(['sh', '-c', script], stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        pid = int(shell.stdout.readline())
        while ': tick ' not in (tmp_path / 'err.txt').read_text() if (tmp_path / 'err.txt').exists() else True:
            time.sleep(0.1)
            assert shell.poll() is None, (tmp_path / 'err.txt').read_text()
        os.kill(pid, signal.SIGINT)
        assert shell.wait(timeout=120) == 130
    finally:
        if shell.poll() is None:
            shell.kill()
    assert 'INTERRUPTED' in (tmp_path / 'out.txt').read_text()
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert processes_mentioning(str(run_dir)) == []

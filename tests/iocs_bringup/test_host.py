"""``iocs host`` on this machine's loopback: the multi-host path without network namespaces.

tests/iocs_bringup/test_multihost.py runs the same on three "hosts" in namespaces, and skips where it
cannot make them; this file runs wherever ROS does, so ``iocs host`` is exercised on every machine.
"""

from __future__ import annotations

import signal
import subprocess
import sys

from conftest import processes_mentioning

from iocs_bringup.orchestrator import run


def host(agents: str, domain_id: int, output, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'iocs_bringup.cli', 'host', '--agents', agents, '--domain-id', str(domain_id),
         '--name', 'here', '--output', str(output), *extra],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def test_a_host_serves_two_agents_of_a_lockstep_run_and_exits_after_it(scenario_path, tmp_path, domain_id, spawn):
    proc = host('2,3', domain_id, tmp_path / 'host', '--once')
    spawn.append(proc)
    result = run(scenario_path, output_dir=tmp_path / 'run', domain_id=domain_id, record=False,
                 remote_agents={2: 'here', 3: 'here'}, progress=lambda _line: None)
    assert result.reason == 'converged', result.reason
    _, stderr = proc.communicate(timeout=120)  # a hang guard: --once exits when the referee leaves
    assert proc.returncode == 0, stderr
    assert 'started agent_2, agent_3' in stderr, stderr
    assert processes_mentioning(str(tmp_path)) == []
    # The same law on the same lock-step ticks: where the agents run makes no difference to the outcome.
    alone = run(scenario_path, output_dir=tmp_path / 'alone', domain_id=domain_id, record=False,
                progress=lambda _line: None)
    assert result.converged_tick == alone.converged_tick


def test_sigint_ends_a_waiting_host_cleanly(tmp_path, domain_id, spawn):
    proc = host('1', domain_id, tmp_path)
    spawn.append(proc)
    assert proc.stderr is not None
    for line in proc.stderr:
        if 'waiting for a run' in line:
            break
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert 'interrupted' in stderr, stderr

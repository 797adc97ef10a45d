"""An agent SIGKILLed in the middle of a free-running run is restarted by the orchestrator (restart=True)."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

import pytest
from conftest import processes_mentioning

from iocs_bringup.orchestrator import run


def agent_pid(marker: str, agent: int) -> int | None:
    """The pid of agent ``agent``'s process among those whose command line mentions ``marker``."""
    for pid in processes_mentioning(marker):
        try:
            cmdline = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if b'iocs_agent.node' in cmdline and f'__ns:=/agent_{agent}'.encode() in cmdline:
            return pid
    return None


def test_a_killed_agent_is_restarted_and_the_formation_converges(scenario_path, tmp_path, domain_id):
    reached = threading.Event()
    killed: list[int] = []

    def progress(line: str) -> None:
        if ': tick ' in line and int(line.split(': tick ')[1].split()[0]) >= 60:
            reached.set()

    def killer() -> None:
        reached.wait(timeout=600)
        pid = agent_pid(str(tmp_path), 2)
        if pid is not None:
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    result = run(scenario_path, ['run.mode=free'], output_dir=tmp_path, domain_id=domain_id, record=False,
                 restart=True, progress=progress)
    thread.join(timeout=10)
    assert killed, 'agent 2 was never found to kill'
    assert result.reason == 'converged', result
    restarts = [e for e in result.events if e.startswith('agent_2 exited with code -9')]
    assert len(restarts) == 1 and 'restarted (1/5' in restarts[0], result.events
    assert result.converged_tick > int(restarts[0].split(' at tick ')[1].split(';')[0])  # re-converged after it
    log = Path(result.run_dir) / 'logs' / 'agent_2.restart1.log'
    assert 'observes' in log.read_text()  # the new agent came up (and joined from where its robot was)
    assert processes_mentioning(result.run_dir) == []


def test_restart_is_refused_in_lockstep(scenario_path, tmp_path):
    with pytest.raises(ValueError, match='free-running'):
        run(scenario_path, output_dir=tmp_path, restart=True, progress=lambda _line: None)
    assert not any(tmp_path.iterdir())

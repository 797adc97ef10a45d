"""Scale-out end to end: packed agents behave exactly like separate processes, and a run with more DDS
participants than LOCALHOST discovery matches gets its own discovery server, on the loopback only."""

import contextlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import processes_mentioning
from rtps_sniffer import RtpsSniffer, external_interfaces

from iocs_agent.scenario import load_scenario
from iocs_bringup.bagread import extract_run, read_bag
from iocs_bringup.orchestrator import run
from iocs_bringup.rig import LOCALHOST_PARTICIPANT_LIMIT
from iocs_sim.batch import simulate
from iocs_sim.world import World

TICKS = 400


def quiet(_line: str) -> None:
    pass


def test_packed_lockstep_equals_batch(scenario_path, tmp_path, domain_id):
    """Agents 0-2 in one process and agent 3 alone in a pack: the same trajectories as the batch
    simulator to 1e-9 m (as test_equivalence for one process per agent)."""
    result = run(scenario_path, [f'run.max_ticks={TICKS}', 'initial.seed=11'], output_dir=tmp_path,
                 domain_id=domain_id, stop_on_convergence=False, progress=quiet, pack=3)
    assert result.reason == 'max_ticks', result.reason
    assert {k for k in result.cpu_seconds if k.startswith('agent')} == {'agents_0-2', 'agents_3'}
    sc = load_scenario(Path(result.run_dir) / 'scenario.yaml')
    recorded = extract_run(read_bag(result.bag_path)).poses[:, :, :2]  # (tick, agent, xy) by the poses' stamps
    batch = simulate(sc.control, sc.formation, sc.initial.draw(sc.num_agents), TICKS, sc.run.convergence_box,
                     world=World.of_scenario(sc), record=True)
    assert recorded.shape == (TICKS + 1, sc.num_agents, 2) and np.isfinite(recorded).all()
    worst = float(np.max(np.hypot(*(recorded - batch.poses[:TICKS + 1, 0, :, :2]).transpose(2, 0, 1))))
    assert worst <= 1e-9, f'largest difference {worst:.3g} m'
    assert result.converged
    assert processes_mentioning(result.run_dir) == []


def test_packed_free_running_run_converges_and_every_agent_commands(scenario_path, tmp_path, domain_id):
    """Four agents in one process, free-running: their steps are taken together, each still commands."""
    result = run(scenario_path, ['run.mode=free'], output_dir=tmp_path, domain_id=domain_id, progress=quiet, pack=4)
    assert result.reason == 'converged', result
    assert {k for k in result.cpu_seconds if k.startswith('agent')} == {'agents_0-3'}
    data = extract_run(read_bag(result.bag_path))
    commanded = np.isfinite(data.commands).all(axis=-1)
    assert commanded.any(axis=0).all()  # every agent's commands reached the recorder
    assert processes_mentioning(result.run_dir) == []


def star_overrides(n: int) -> list[str]:
    """``n`` agents on a circle of 200 px around the arena's centre, every follower observing the leader
    (depth 1: converges about as fast as scenario A, whatever ``n``)."""
    angles = [2 * math.pi * k / n for k in range(n)]
    desired = ', '.join(f'[{320 + 200 * math.sin(a):.3f}, {240 + 200 * math.cos(a):.3f}]' for a in angles)
    edges = ', '.join(f'[{i}, 0]' for i in range(1, n))
    return [f'agents={n}', f'phases=[{{start_tick: 0, desired: [{desired}]}}]', f'graph={{edges: [{edges}]}}']


CHILD_RUN = '''
import dataclasses, json, sys
from iocs_bringup.orchestrator import run
args = json.loads(sys.argv[1])
lines = []
result = run(args['scenario'], args['overrides'], output_dir=args['output'], domain_id=args['domain'],
             progress=lines.append, startup_timeout=240.0)
print(json.dumps({'result': dataclasses.asdict(result), 'lines': lines}))
'''


def run_in_child(scenario, overrides, output, domain):
    """``orchestrator.run`` in a new Python process; returns (RunResult as a dict, progress lines)."""
    args = json.dumps({'scenario': str(scenario), 'overrides': overrides, 'output': str(output), 'domain': domain})
    proc = subprocess.run([sys.executable, '-c', CHILD_RUN, args], capture_output=True, text=True, check=True)
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return out['result'], out['lines']


def test_a_run_over_32_participants_starts_a_loopback_discovery_server_and_converges(scenario_path, tmp_path,
                                                                                      domain_id):
    """HEAVY (about 30 Python processes on 2 cores): 29 agent processes + sim + referee + recorder + the
    orchestrator = 33 participants, one more than LOCALHOST discovery matches (without the server such a
    run never starts). Lock-step, seed 22: converges at tick 140 in the batch simulator."""
    n = 29
    try:
        sniffers = [RtpsSniffer(i) for i in external_interfaces()]
        loopback = RtpsSniffer('lo')
    except PermissionError:
        pytest.skip('raw sockets need root')
    with contextlib.ExitStack() as stack:
        for sniffer in [loopback, *sniffers]:
            stack.enter_context(sniffer)
        # In a process of its own: Fast DDS keeps a process's discovery server for good (the orchestrator
        # refuses a later run with other discovery in the same process), and this pytest process runs on.
        result, lines = run_in_child(scenario_path, [*star_overrides(n), 'initial.seed=22', 'run.max_ticks=400'],
                                     tmp_path, domain_id)
    assert result['reason'] == 'converged', (result['reason'], lines[-5:])
    assert 100 <= result['converged_tick'] <= 200
    assert len([k for k in result['cpu_seconds'] if k.startswith('agent')]) == n
    assert n + 4 > LOCALHOST_PARTICIPANT_LIMIT
    run_dir = Path(result['run_dir'])
    assert any(f'discovery server on 127.0.0.1:{6400 + domain_id}' in line for line in lines), lines[:5]
    log = (run_dir / 'logs' / 'discovery_server.log').read_text()
    assert 'Participant Type:   SERVER' in log and f'UDPv4:[127.0.0.1]:{6400 + domain_id}' in log
    assert 'Server shut down' in log  # it was ended with SIGINT, not killed
    # The server (its argv names the run's profile file) and every node are gone.
    assert processes_mentioning(str(run_dir)) == []
    assert loopback.rtps > 0
    assert [s.rtps for s in sniffers] == [0] * len(sniffers), [(s.interface, s.rtps) for s in sniffers]

"""Agents on several machines: ``iocs run --remote-agents`` + ``iocs host``, in network namespaces of the test.

Three "hosts" (namespaces ``iocs<pid>-main``, ``-h1``, ``-h2``) on a bridge of their own (see
tests/netns_lab.py): the run (referee, simulator, agent 0) on ``main``, agents 1 and 2 on ``h1``,
agent 3 on ``h2``, every process with ``--interface lan0`` (UDP on that interface only). Loss and
delay are iptables and NFQUEUE rules inside the hosts' namespaces; nothing touches the machine's own
interfaces or tables. Without root, ``ip netns``, iptables-legacy or NFQUEUE these tests skip.
"""

from __future__ import annotations

import contextlib
import time

import pytest
from conftest import processes_mentioning
from netns_lab import Lab, MultiHostRun, PortSniffer, domain_ports, unavailable
from rtps_sniffer import external_interfaces

from iocs_bringup.orchestrator import run

REASON = unavailable()
needs_lab = pytest.mark.skipif(bool(REASON), reason=f'no network namespaces here: {REASON}')
PLACEMENT = {'main': (0,), 'h1': (1, 2), 'h2': (3,)}
PARTITION_SECONDS = 5.0


@pytest.fixture
def lab():
    with Lab(list(PLACEMENT)) as built:
        yield built


@pytest.fixture
def multihost(lab, domain_id, tmp_path):
    runs: list[MultiHostRun] = []

    def make(**kw) -> MultiHostRun:
        mh = MultiHostRun(lab, 'circle_4', PLACEMENT, domain_id, tmp_path, **kw)
        runs.append(mh)
        return mh
    yield make
    for mh in runs:
        mh.close()
    assert processes_mentioning(str(tmp_path)) == []


def converged(summary: dict) -> bool:
    return summary['reason'] == 'converged' and summary['converged']


@needs_lab
def test_three_hosts_converge_and_nothing_leaves_the_bridge(lab, multihost, domain_id):
    mh = multihost()
    sniffers = [PortSniffer(i) for i in external_interfaces()]
    host_loopback = PortSniffer('lo', ports=domain_ports(domain_id))  # the machine's own lo, this run's ports
    bridge = [PortSniffer(port, lab.switch) for port in lab.ports()]
    with contextlib.ExitStack() as stack:
        for sniffer in [*sniffers, host_loopback, *bridge]:
            stack.enter_context(sniffer)
        mh.start()
        summary = mh.finish()
    assert converged(summary), mh.stderr_tail
    assert summary['events'] == []
    # Every host spoke on its own veth, and nothing of the run left by any other interface.
    assert all(s.rtps > 0 for s in bridge), [(s.interface, s.rtps) for s in bridge]
    assert [s.rtps for s in sniffers] == [0] * len(sniffers), [(s.interface, s.rtps) for s in sniffers]
    assert host_loopback.rtps == 0
    assert [p.returncode for p in mh.hosts] == [0, 0]  # the hosts saw the run end and exited (--once)


@needs_lab
def test_twenty_percent_loss_and_50_ms_delay_on_every_link_still_converge(lab, multihost):
    lab.impair(loss=0.2, delay=0.05)
    ticks = []
    for _ in range(2):
        mh = multihost()
        mh.start()
        summary = mh.finish()
        assert converged(summary), mh.stderr_tail
        ticks.append(summary['converged_tick'])
    # The faults really happened: packets dropped by the statistic rule and queued to the delayer.
    for name in PLACEMENT:
        rules = lab.counters(name)
        dropped = [line for line in rules.splitlines() if 'statistic' in line]
        queued = [line for line in rules.splitlines() if 'NFQUEUE' in line]
        assert dropped and int(dropped[0].split()[0]) > 0, rules
        assert queued and int(queued[0].split()[0]) > 0, rules
    print('converged at ticks', ticks)


@needs_lab
def test_a_partitioned_host_rejoins_and_the_formation_converges(lab, multihost):
    mh = multihost()
    mh.start()
    cut_at = mh.wait_for_tick(40)
    lab.partition('h1')  # agents 1 and 2: no poses, no states, no commands reach the robots
    time.sleep(PARTITION_SECONDS)  # the fault itself
    lab.heal('h1')
    summary = mh.finish()
    assert converged(summary), mh.stderr_tail
    # It converged after the cut had ended (5 s = 250 ticks after it began).
    assert summary['converged_tick'] > cut_at + PARTITION_SECONDS / 0.02 * 0.5, summary['converged_tick']
    assert summary['events'] == []  # a 5 s cut is shorter than the DDS lease: nobody left the graph


def test_a_remote_agent_that_never_comes_is_named_with_its_host(scenario_path, tmp_path, domain_id):
    result = run(scenario_path, ['run.mode=free'], output_dir=tmp_path, domain_id=domain_id, record=False,
                 remote_agents={3: 'pi-c', 2: 'pi-b'}, remote_timeout=5.0, progress=lambda _line: None)
    assert result.reason.startswith('error: remote agents did not appear'), result.reason
    assert 'agent(s) 2 should come from pi-b' in result.reason
    assert 'agent(s) 3 should come from pi-c' in result.reason
    assert f'iocs host --agents 3 --domain-id {domain_id}' in result.reason
    assert processes_mentioning(result.run_dir) == []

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
from conftest import SCENARIOS, processes_mentioning
from netns_lab import Lab, MultiHostRun, domain_ports, netns_sniffer, unavailable
from rtps_sniffer import RtpsSniffer, external_interfaces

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
    sniffers = [RtpsSniffer(i) for i in external_interfaces()]
    host_loopback = RtpsSniffer('lo', ports=domain_ports(domain_id))  # the machine's own lo, this run's ports
    bridge = [netns_sniffer(port, lab.switch) for port in lab.ports()]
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
def test_twenty_percent_loss_and_50_ms_delay_on_every_link_carry_the_run_and_converge_in_the_model(lab, multihost):
    """20 % loss and 50 ms delay on every link: the run works over it, and the policy converges under it.

    Convergence of the real processes is not asserted: on this shared 2-core machine, with the test
    at nice 10, it depends on CPU load, not on the network. In the failing runs every agent on both
    remote hosts stopped for "own pose stopped arriving" (no pose for 0.25 s; 20 % independent loss
    makes that about 1e-8 likely) at the same instants, i.e. the nice-10 processes (agents, simulator,
    and the NFQUEUE delayers every packet between hosts waits in) were starved for hundreds of ms:
    the formation then oscillated to max_ticks (worst error 0.1-7 m), or every robot stood still for
    5 s and the run ended as a deadlock. That happened at 10 % loss and 20 ms too (1 run of 7 here, a deadlock).
    So the test asserts what holds whatever the load:

    - the policy (the same AgentCore, agents on the same hosts) converges under exactly this loss
      and delay in the deterministic network model of tests/netsim.py, for five network seeds;
    - on real processes in the namespaces, the run is carried by the impaired network to a regular
      end (converged, max_ticks or deadlock: not an error or a stall of the poses), the remote hosts
      exit cleanly, and the faults really happened (packets dropped and delayed on every host).

    Convergence of the real processes is measured by bench/network.py (docs/network.md, "Measured").
    """
    from netsim import Network, free_running

    from iocs_agent.runtime import NeighbourPolicy
    from iocs_agent.scenario import load_scenario

    sc = load_scenario(SCENARIOS / 'circle_4.yaml', ['run.mode=free'])
    hosts = [k for k, agents in enumerate(PLACEMENT.values()) for _ in agents]
    for seed in range(5):
        outcome = free_running(sc, hosts, Network(loss=0.2, delay=0.05, seed=seed), NeighbourPolicy(),
                               max_ticks=1500, seed=1)
        assert outcome.converged_tick is not None, (seed, outcome)

    lab.impair(loss=0.2, delay=0.05)
    mh = multihost()
    mh.start()
    summary = mh.finish()
    assert summary['reason'] in ('converged', 'max_ticks', 'deadlock'), mh.stderr_tail
    assert summary['ticks'] > 0 and summary['events'] == [], summary
    assert [p.returncode for p in mh.hosts] == [0, 0]
    # The faults really happened: packets dropped by the statistic rule and queued to the delayer.
    for name in PLACEMENT:
        rules = lab.counters(name)
        dropped = [line for line in rules.splitlines() if 'statistic' in line]
        queued = [line for line in rules.splitlines() if 'NFQUEUE' in line]
        assert dropped and int(dropped[0].split()[0]) > 0, rules
        assert queued and int(queued[0].split()[0]) > 0, rules
    print('real run:', summary['reason'], summary['converged_tick'], 'max excursion', summary['max_excursion_m'])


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

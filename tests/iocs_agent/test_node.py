"""The agent node with real rclpy: what it listens to, and several agents sharing one process."""

import time

import numpy as np
import pytest
from conftest import SCENARIOS
from rclpy.executors import SingleThreadedExecutor

from iocs_agent.formation import in_box
from iocs_agent.node import AgentNode, PackedAgents
from iocs_agent.scenario import ScenarioError, load_scenario
from iocs_agent.yamlsafe import dump
from iocs_bringup.referee import RefereeNode
from iocs_sim.node import SimNode


def test_agent_subscribes_only_to_itself_its_neighbours_and_the_goal(scenario_path, context):
    node = AgentNode(3, str(scenario_path), context=context)
    try:
        topics = sorted(name for name, _ in node.get_subscriber_names_and_types_by_node('iocs_agent', '/agent_3'))
        assert topics == ['/agent_1/pose', '/agent_1/state', '/agent_2/pose', '/agent_2/state', '/agent_3/pose',
                          '/formation_goal']
        published = sorted(name for name, _ in node.get_publisher_names_and_types_by_node('iocs_agent', '/agent_3'))
        assert '/agent_3/cmd_vel' in published and '/agent_3/state' in published
        assert not any(t.startswith('/agent_0') for t in topics)  # agent 3 does not observe the leader
    finally:
        node.destroy_node()


def test_agents_of_one_process_subscribe_to_a_topic_they_share_once(scenario_path, context):
    """Agents 1-3 in a pack: every topic one of them needs is subscribed once, by a node that needs it."""
    pack = PackedAgents()
    nodes = [AgentNode(i, str(scenario_path), context=context, pack=pack) for i in (1, 2, 3)]
    try:
        own = {}
        for node in nodes:
            topics = {name for name, _ in node.get_subscriber_names_and_types_by_node(
                'iocs_agent', f'/agent_{node.agent_id}')} - {'/formation_goal'}
            allowed = {f'/agent_{j}/{kind}' for j in node.neighbours for kind in ('pose', 'state')}
            assert topics <= allowed | {f'/agent_{node.agent_id}/pose'}, node.agent_id
            own[node.agent_id] = topics
        needed = set().union(*({f'/agent_{j}/pose' for j in [n.agent_id, *n.neighbours]}
                               | {f'/agent_{j}/state' for j in n.neighbours} for n in nodes))
        subscribed = [t for topics in own.values() for t in topics]
        assert sorted(subscribed) == sorted(needed)  # each once: no topic twice
        assert pack.subscriptions == len(needed) < sum(1 + 2 * len(n.neighbours) for n in nodes)
    finally:
        for node in nodes:
            node.destroy_node()


def test_unknown_agent_id_is_a_clear_error(scenario_path, context):
    with pytest.raises(ScenarioError, match='agent_id 7'):
        AgentNode(7, str(scenario_path), context=context)


def test_sim_and_four_agents_in_one_process_converge(scenario_path, context):
    sim = SimNode(str(scenario_path), context=context)
    referee = RefereeNode(str(scenario_path), autostart=True, context=context)
    agents = [AgentNode(i, str(scenario_path), context=context) for i in range(4)]
    executor = SingleThreadedExecutor(context=context)
    for node in [sim, referee, *agents]:
        executor.add_node(node)
    desired = sim.scenario.formation.desired_at(0)
    box = sim.scenario.run.convergence_box
    converged_at = None
    deadline = time.monotonic() + 120
    try:
        while converged_at is None and time.monotonic() < deadline and sim.tick < 400:
            executor.spin_once(timeout_sec=0.05)
            if sim.tick > 0 and in_box(sim.poses[:, :2], desired, box):
                converged_at = sim.tick
    finally:
        for node in [sim, referee, *agents]:
            node.destroy_node()
    assert converged_at is not None and converged_at <= 300
    assert all(a.core.stepped_tick >= converged_at - 1 for a in agents)
    assert np.all(np.isfinite(sim.poses))


def test_with_the_safety_stage_an_agent_also_hears_its_own_sensing_only(tmp_path, context):
    sc = load_scenario(SCENARIOS / 'epuck_static.yaml', ['control.safety=barrier'])
    path = tmp_path / 'scenario.yaml'
    path.write_text(dump(dict(sc.raw)))
    node = AgentNode(3, str(path), context=context)
    try:
        topics = sorted(name for name, _ in node.get_subscriber_names_and_types_by_node('iocs_agent', '/agent_3'))
        assert topics == ['/agent_1/pose', '/agent_1/state', '/agent_2/pose', '/agent_2/state', '/agent_3/nearby',
                          '/agent_3/pose', '/agent_3/proximity', '/formation_goal']
    finally:
        node.destroy_node()

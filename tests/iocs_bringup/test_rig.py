"""The rig of every backend, as data: no ROS graph, no processes."""

from pathlib import Path

import pytest
from conftest import REPO, SCENARIOS

from epuck_bridge.config import load_hardware
from iocs_agent.scenario import load_scenario
from iocs_bringup.rig import (
    BACKENDS,
    LOCALHOST_PARTICIPANT_LIMIT,
    RigError,
    RigOptions,
    backend_for,
    config_dir,
    discovery_for,
    is_server_address,
    rig_for,
    ros_parameters,
)
from iocs_vision.config import load_camera_config

RUN = Path('/tmp/iocs-rig-test-run')


def scenario_of(backend, name='paper_static', extra=()):
    return load_scenario(SCENARIOS / f'{name}.yaml', [*extra, *backend.scenario_overrides])


def test_sim_rig_has_the_referee_the_sim_the_agents_and_the_recorder():
    backend = backend_for('sim')
    rig = rig_for(scenario_of(backend), backend, RigOptions(RUN))
    assert [p.name for p in rig.processes] == ['recorder', 'referee', 'sim', 'agent_0', 'agent_1', 'agent_2',
                                               'agent_3']
    assert {(p.node, p.namespace) for p in rig.processes if p.role == 'agent'} == {
        ('iocs_agent', f'/agent_{i}') for i in range(4)}
    assert rig.truth_topics == tuple(f'/agent_{i}/pose' for i in range(4))
    assert rig.truth_array == '/sim/poses' and rig.publishers['/sim/poses'] == {'/iocs_sim'}
    assert rig.publishers['/agent_2/pose'] == {'/iocs_sim'}
    assert rig.publishers['/agent_2/cmd_vel'] == {'/agent_2/iocs_agent'}
    assert rig.publishers['/formation_goal'] == {'/iocs_referee'}
    assert '/clock' in rig.record_topics and '/agent_3/state' in rig.record_topics
    assert not rig.camera and rig.participants == 8


def test_camera_rig_judges_on_the_truth_and_lets_only_the_vision_node_publish_poses():
    backend = backend_for('sim', camera=True)
    assert backend.scenario_overrides == ('run.sim_collisions=true',)  # lock-step or free, as the scenario says
    camera = load_camera_config(REPO / 'config' / 'camera' / 'rendered.yaml')
    rig = rig_for(scenario_of(backend), backend, RigOptions(RUN, camera=camera))
    assert rig.backend == 'sim+camera' and rig.camera
    assert rig.truth_topics == tuple(f'/sim/truth/agent_{i}/pose' for i in range(4))
    assert rig.truth_array == '/sim/poses' and rig.publishers['/sim/poses'] == {'/iocs_sim'}
    assert rig.publishers['/agent_0/pose'] == {'/iocs_vision'}
    assert rig.publishers['/sim/truth/agent_0/pose'] == {'/iocs_sim'}
    assert {'/sim/truth/agent_1/pose', '/vision/diagnostics'} <= set(rig.record_topics)
    assert '/clock' in rig.record_topics  # paper_static is lock-step: so is its camera loop
    sim = rig.by_role('pose_source')[0]
    assert sim.parameters['pose_prefix'] == '/sim/truth'
    with pytest.raises(RigError, match='camera settings'):
        rig_for(scenario_of(backend), backend, RigOptions(RUN))


def test_emulated_bridges_wait_for_their_robots_device_links():
    backend = backend_for('emulated')
    rig = rig_for(scenario_of(backend, 'epuck_static'), backend, RigOptions(RUN))
    bridges = rig.by_role('bridge')
    assert [b.namespace for b in bridges] == [f'/agent_{i}' for i in range(4)]
    for i, bridge in enumerate(bridges):
        link = RUN.resolve() / 'devices' / f'agent_{i}'
        assert bridge.parameters['device'] == str(link) == bridge.device
        assert bridge.start_after == (link,)
        assert f'/agent_{i}/odom' in rig.record_topics
    assert rig.publishers['/agent_1/pose'] == {'/iocs_emulated_robots'}
    assert rig.truth_array == ''  # the emulated robots publish one pose topic per robot, and no array
    order = [p.role for p in rig.processes]
    assert order.index('pose_source') < order.index('bridge')  # the links exist before a bridge starts


def test_epuck_rig_uses_the_hardware_files_devices_and_the_vision_node():
    backend = backend_for('epuck')
    sc = scenario_of(backend, 'epuck_static')
    hw = load_hardware(REPO / 'config' / 'hardware' / 'epuck.yaml', 4)
    camera = load_camera_config(REPO / 'config' / 'camera' / 'webcam.yaml')
    rig = rig_for(sc, backend, RigOptions(RUN, camera=camera, hardware=hw))
    assert [b.device for b in rig.by_role('bridge')] == [r.device for r in sorted(hw.robots, key=lambda r: r.agent)]
    assert all(b.start_after == () for b in rig.by_role('bridge'))
    assert rig.by_role('vision') and rig.publishers['/agent_0/pose'] == {'/iocs_vision'}
    external = rig_for(sc, backend, RigOptions(RUN, hardware=hw))
    assert not external.by_role('vision') and external.publishers['/agent_0/pose'] == frozenset()
    with pytest.raises(RigError, match='hardware file'):
        rig_for(sc, backend, RigOptions(RUN, camera=camera))


def test_unknown_backends_are_refused():
    with pytest.raises(RigError, match='known'):
        backend_for('turtlebot')
    assert set(BACKENDS) >= {'sim', 'sim+camera', 'emulated', 'emulated+camera', 'epuck'}


def test_emulated_robots_seen_through_the_camera_are_the_whole_hardware_path():
    backend = backend_for('emulated', camera=True)
    camera = load_camera_config(REPO / 'config' / 'camera' / 'rendered.yaml')
    rig = rig_for(scenario_of(backend, 'epuck_static'), backend, RigOptions(RUN, camera=camera, seed=3))
    assert [p.role for p in rig.processes] == ['recorder', 'referee', 'pose_source', 'camera', 'vision',
                                               *['bridge'] * 4, *['agent'] * 4]
    robots = rig.by_role('pose_source')[0]
    assert robots.parameters['pose_prefix'] == '/sim/truth' and robots.parameters['seed'] == 3
    assert rig.truth_topics == tuple(f'/sim/truth/agent_{i}/pose' for i in range(4))
    assert rig.truth_array == ''  # the emulated robots publish one true pose per topic
    assert rig.publishers['/sim/truth/agent_2/pose'] == {'/iocs_emulated_robots'}
    assert rig.publishers['/agent_2/pose'] == {'/iocs_vision'} and rig.camera
    assert '/agent_2/odom' in rig.record_topics and '/sim/truth/agent_2/pose' in rig.record_topics


def scenario_of_n(backend, n):
    desired = ', '.join(f'[{40 + 60 * (k % 10)}, {40 + 60 * (k // 10)}]' for k in range(n))  # apart for e-puck bodies
    return scenario_of(backend, extra=(f'agents={n}', f'phases=[{{start_tick: 0, desired: [{desired}]}}]'))


def test_a_run_beyond_what_localhost_discovery_matches_gets_a_discovery_server_or_is_refused():
    backend = backend_for('sim')
    sc = scenario_of_n(backend, 29)  # + referee + sim + recorder + the orchestrator's monitor = 33
    assert rig_for(sc, backend, RigOptions(RUN)).discovery == 'server'
    assert rig_for(sc, backend, RigOptions(RUN, discovery='server')).discovery == 'server'
    with pytest.raises(RigError, match='at most 32.*--pack'):
        rig_for(sc, backend, RigOptions(RUN, discovery='simple'))
    small = rig_for(sc, backend, RigOptions(RUN, record=False))
    assert small.participants == 32 and small.discovery == 'simple'
    assert rig_for(sc, backend, RigOptions(RUN, record=False, discovery='server')).discovery == 'server'
    with pytest.raises(RigError, match='discovery must be one of'):
        rig_for(sc, backend, RigOptions(RUN, discovery='multicast'))


def test_discovery_for_decides_on_the_participant_count():
    assert discovery_for(LOCALHOST_PARTICIPANT_LIMIT, 'auto') == 'simple'
    assert discovery_for(LOCALHOST_PARTICIPANT_LIMIT + 1, 'auto') == 'server'
    assert discovery_for(3, 'server') == 'server'
    assert discovery_for(3, 'simple') == 'simple'
    with pytest.raises(RigError, match='needs 33 ROS processes'):
        discovery_for(33, 'simple')


def test_packed_agents_share_processes_but_stay_nodes_of_their_own():
    backend = backend_for('sim')
    sc = scenario_of_n(backend, 7)
    rig = rig_for(sc, backend, RigOptions(RUN, pack=3))
    agents = rig.by_role('agent')
    assert [p.name for p in agents] == ['agents_0-2', 'agents_3-5', 'agents_6']
    assert [p.module for p in agents] == ['iocs_agent.pack'] * 3
    assert [p.args for p in agents] == [('--agents', '0,1,2'), ('--agents', '3,4,5'), ('--agents', '6')]
    assert [[n.full_name for n in p.nodes] for p in agents] == [
        [f'/agent_{i}/iocs_agent' for i in ids] for ids in ([0, 1, 2], [3, 4, 5], [6])]
    unpacked = rig_for(sc, backend, RigOptions(RUN))
    # The same nodes, the same publisher rules and the same parameters, in fewer processes.
    assert rig.expected_nodes() == unpacked.expected_nodes()
    assert ('iocs_agent', '/agent_4') in rig.expected_nodes()
    assert rig.publishers == unpacked.publishers
    assert rig.publishers['/agent_4/state'] == {'/agent_4/iocs_agent'}
    assert rig.participants == unpacked.participants - 4
    files = (Path('/x/scenario.yaml'), Path('/x/bag'))
    assert ros_parameters(rig, *files) == ros_parameters(unpacked, *files)
    assert ros_parameters(rig, *files)['/agent_5/iocs_agent']['ros__parameters'] == {
        'agent_id': 5, 'pose_publishers': '/iocs_sim'}
    assert all(p.more_nodes == () and p.args == () for p in unpacked.processes)
    with pytest.raises(RigError, match='at least 1'):
        rig_for(sc, backend, RigOptions(RUN, pack=0))


def test_packing_brings_a_large_run_under_the_localhost_limit():
    backend = backend_for('sim')
    sc = scenario_of_n(backend, 64)
    assert rig_for(sc, backend, RigOptions(RUN)).discovery == 'server'
    packed = rig_for(sc, backend, RigOptions(RUN, pack=8))
    assert packed.participants == 8 + 4 and packed.discovery == 'simple'
    assert len(packed.expected_nodes()) == 64 + 3


def test_remote_agents_are_expected_not_started_and_only_local_agents_are_packed():
    backend = backend_for('sim')
    sc = scenario_of_n(backend, 7)
    rig = rig_for(sc, backend, RigOptions(RUN, pack=3, remote_agents=(1, 5)))
    assert [p.name for p in rig.by_role('agent')] == ['agents_0_2_3', 'agents_4_6']
    assert [p.args for p in rig.by_role('agent')] == [('--agents', '0,2,3'), ('--agents', '4,6')]
    assert [p.name for p in rig.remote] == ['agent_1', 'agent_5']
    assert all(p.module == 'iocs_agent.node' and p.more_nodes == () for p in rig.remote)
    # Waited for and judged like the others: the same nodes and publisher rules as a run of all-local agents.
    local = rig_for(sc, backend, RigOptions(RUN))
    assert rig.expected_nodes() == local.expected_nodes()
    assert rig.publishers == local.publishers and rig.publishers['/agent_5/cmd_vel'] == {'/agent_5/iocs_agent'}
    assert rig.participants == local.participants - 5
    assert '/agent_5/iocs_agent' not in ros_parameters(rig, Path('/x/scenario.yaml'), None)
    with pytest.raises(RigError, match=r'remote agents \[7\] are not agents'):
        rig_for(sc, backend, RigOptions(RUN, remote_agents=(7,)))


def test_only_localhost_discovery_is_limited_and_an_address_names_someone_elses_server():
    n = LOCALHOST_PARTICIPANT_LIMIT + 1
    assert discovery_for(n, 'auto', 'SUBNET') == 'simple'  # multicast on a network: no LOCALHOST limit
    assert discovery_for(n, 'simple', 'SUBNET') == 'simple'
    assert discovery_for(n, '192.168.1.10:11811') == 'external'
    assert is_server_address('192.168.1.10:11811') and is_server_address('pc-a:11811')
    assert not any(is_server_address(t) for t in ('server', '192.168.1.10', ':11811', 'a:0', 'a:70000', 'a:x'))
    backend = backend_for('sim')
    rig = rig_for(scenario_of_n(backend, 40), backend, RigOptions(RUN, discovery='auto', discovery_range='SUBNET'))
    assert rig.discovery == 'simple'


def test_the_params_file_gives_every_node_its_own_parameters():
    backend = backend_for('sim')
    rig = rig_for(scenario_of(backend), backend, RigOptions(RUN, seed=7, view_port=9000))
    params = ros_parameters(rig, Path('/x/scenario.yaml'), Path('/x/bag'))
    assert params['/**']['ros__parameters'] == {'scenario_file': '/x/scenario.yaml'}
    assert params['/agent_2/iocs_agent']['ros__parameters'] == {'agent_id': 2, 'pose_publishers': '/iocs_sim'}
    assert params['/iocs_sim']['ros__parameters'] == {'seed': 7}
    assert params['/iocs_view']['ros__parameters'] == {'port': 9000}
    recorder = params['/iocs_recorder']['ros__parameters']
    assert recorder['bag_path'] == '/x/bag' and '/agent_0/pose=geometry_msgs/msg/PoseStamped' in recorder['topics']
    assert '/iocs_recorder' not in ros_parameters(rig, Path('/x/scenario.yaml'), None)


def test_config_dir_honours_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv('IOCS_CONFIG_DIR', str(tmp_path))
    assert config_dir() == tmp_path
    monkeypatch.delenv('IOCS_CONFIG_DIR')
    assert config_dir() == REPO / 'config'

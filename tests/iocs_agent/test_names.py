"""Topic names and their parsers; offline modules stay free of rclpy."""

import subprocess
import sys

import pytest

from iocs_agent import names


def test_agent_topics_round_trip():
    for i in (0, 7, 63):
        assert names.parse_agent_topic(names.pose_topic(i)) == (i, 'pose')
        assert names.parse_agent_topic(names.state_topic(i)) == (i, 'state')
        assert names.parse_agent_topic(names.cmd_topic(i)) == (i, 'cmd_vel')
        assert names.parse_agent_topic(names.odom_topic(i)) == (i, 'odom')
        assert names.parse_truth_topic(names.truth_topic(i)) == i
        assert names.parse_agent_topic(names.truth_topic(i)) is None


@pytest.mark.parametrize('topic', ['/agent_/pose', '/agent_01/pose', '/agent_x/pose', '/agent_1', '/agent_1/a/b',
                                   'agent_1/pose', '/formation_goal', '/sim/truth/agent_1/state', ''])
def test_other_topics_are_not_agent_topics(topic):
    assert names.parse_agent_topic(topic) is None
    assert names.parse_truth_topic(topic) is None


def test_offline_tools_do_not_import_rclpy():
    modules = ('iocs_agent.names', 'iocs_bringup.bagread', 'iocs_bringup.analysis', 'iocs_bringup.tracker',
               'iocs_sim.batch', 'iocs_bringup.rig', 'iocs_bringup.processes')
    code = f'import sys, {", ".join(modules)}\nprint(sorted(m for m in sys.modules if m.startswith("rclpy")))'
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == '[]'

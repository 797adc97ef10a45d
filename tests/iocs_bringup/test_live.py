"""The live view with real rclpy: markers on /iocs/markers and the web page's scene over HTTP."""

import json
import urllib.request

import numpy as np
import pytest
import rclpy
from conftest import spin_until
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from visualization_msgs.msg import Marker, MarkerArray

from iocs_agent import names, qos
from iocs_agent.conversions import formation_to_msg, pose_to_msg
from iocs_agent.formation import Formation, Phase, two_predecessor_graph
from iocs_bringup.live import MARKER_TOPIC, LiveViewNode
from iocs_msgs.msg import AgentState

DESIRED = np.array([[0.8, 0.9], [0.5, 0.6], [0.8, 0.3]])


@pytest.fixture
def graph(domain_id):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    view = LiveViewNode(context=ctx, parameter_overrides=[Parameter('port', value=0)])
    feeder = rclpy.create_node('feeder', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(view)
    executor.add_node(feeder)
    yield view, feeder, executor
    view.shutdown()
    executor.shutdown()
    view.destroy_node()
    feeder.destroy_node()
    rclpy.try_shutdown(context=ctx)



def test_view_draws_what_the_agents_publish(graph):
    view, feeder, executor = graph
    formation = Formation(3, two_predecessor_graph(3), (Phase(0, DESIRED),))
    goal_pub = feeder.create_publisher(type(formation_to_msg(formation, 0.02, 0)), names.GOAL_TOPIC, qos.GOAL_QOS)
    goal_pub.publish(formation_to_msg(formation, 0.02, 0))
    assert spin_until(executor, lambda: view.formation is not None)
    pose_pubs = [feeder.create_publisher(PoseStamped, names.pose_topic(i), 10) for i in range(3)]
    state_pubs = [feeder.create_publisher(AgentState, names.state_topic(i), 10) for i in range(3)]
    got = []
    feeder.create_subscription(MarkerArray, MARKER_TOPIC, got.append, 10)
    poses = np.array([[0.2, 0.3, 0.0], [0.4, 0.5, np.pi / 2], [0.6, 0.1, np.pi]])

    def publish():
        for i in range(3):
            pose_pubs[i].publish(pose_to_msg(poses[i], 7 * 20_000_000))
            state = AgentState(agent_id=i, tick=7)
            state.intermediate_point.x = 0.1  # 0.1 m ahead of the robot
            state_pubs[i].publish(state)

    assert spin_until(executor, lambda: (publish() or True) and len(view.current_scene()['robots']) == 3
                      and len(view.states) == 3 and got)
    scene = json.loads(urllib.request.urlopen(f'http://127.0.0.1:{view.port}/scene.json', timeout=5).read())
    assert scene['tick'] == 7
    assert [r['id'] for r in scene['robots']] == [0, 1, 2]
    robot1 = scene['robots'][1]
    assert (robot1['x'], robot1['y']) == pytest.approx((0.4, 0.5))
    assert robot1['intermediate'] == pytest.approx([0.4, 0.6])  # 0.1 m ahead of a robot facing +y
    assert scene['desired'] == DESIRED.tolist() and scene['edges'] == [[1, 0], [2, 1], [2, 0]]
    html = urllib.request.urlopen(f'http://127.0.0.1:{view.port}/', timeout=5).read().decode()
    assert '<canvas' in html and 'scene.json' in html and '__PALETTE__' not in html
    kinds = [m.type for m in got[-1].markers]
    assert kinds.count(Marker.CYLINDER) == 3 and kinds.count(Marker.ARROW) == 3 and Marker.LINE_LIST in kinds
    assert got[-1].markers[0].header.frame_id == 'world'


def test_unknown_path_is_404(graph):
    view, _, _ = graph
    with pytest.raises(urllib.error.HTTPError, match='404'):
        urllib.request.urlopen(f'http://127.0.0.1:{view.port}/nope', timeout=5)

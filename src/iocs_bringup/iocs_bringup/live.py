"""Live view of a running formation: RViz/Foxglove markers and a web page that needs neither.

``iocs view`` (or ``iocs run ... --view``) starts :class:`LiveViewNode`. It listens to the goal,
every agent's pose and state, and

* publishes ``/iocs/markers`` (visualization_msgs/MarkerArray, frame ``world``): robots, headings,
  intermediate points, desired positions and graph edges, for RViz or Foxglove;
* serves http://127.0.0.1:8765/ : a page that draws the same scene in the browser, refreshed ten
  times a second from ``/scene.json``. Only this machine can reach it (it binds to 127.0.0.1).

Parameters: ``port`` (int, 8765; 0 picks a free one), ``rate`` (Hz, 10), ``trail`` (ticks, 400).
"""

from __future__ import annotations

import json
import sys
import threading
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from iocs_agent import names, qos
from iocs_agent.conversions import msg_to_formation, msg_to_pose, stamp_to_ns
from iocs_agent.formation import Formation
from iocs_agent.geometry import rotate
from iocs_agent.runtime import tick_of_stamp
from iocs_agent.scenario import ScenarioError, scenario_from_yaml
from iocs_agent.spin import NODE_DEFAULTS, run_node
from iocs_msgs.msg import AgentState, FormationGoal

MARKER_TOPIC = '/iocs/markers'
PALETTE = ['#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b', '#e377c2', '#7f7f7f', '#bcbd22',
           '#17becf']


def scene(formation: Formation | None, poses: dict[int, np.ndarray], states: dict[int, tuple[int, np.ndarray]],
          trails: dict[int, deque], arena: tuple[float, float] | None, tick: int | None) -> dict[str, Any]:
    """What the view draws, as plain numbers (world frame, metres, radians)."""
    robots = []
    for i, pose in sorted(poses.items()):
        robot = {'id': i, 'x': float(pose[0]), 'y': float(pose[1]), 'heading': float(pose[2]),
                 'trail': [list(p) for p in trails.get(i, [])]}
        if i in states:
            r = rotate(pose[2], states[i][1]) + pose[:2]
            robot['intermediate'] = [float(r[0]), float(r[1])]
        robots.append(robot)
    out: dict[str, Any] = {'robots': robots, 'tick': tick, 'arena': list(arena) if arena else None}
    if formation is not None:
        desired = formation.desired_at(tick or 0)
        out['desired'] = desired.tolist()
        out['edges'] = [list(e) for e in formation.edges]
    return out


def markers(view: dict[str, Any], stamp: Any) -> MarkerArray:
    """A MarkerArray of a :func:`scene`: one sphere and arrow per robot, crosses, goal cubes, edges."""
    array = MarkerArray()

    def marker(ns: str, mid: int, kind: int, colour: str, scale: tuple[float, float, float]) -> Marker:
        m = Marker()
        m.header.frame_id = names.WORLD_FRAME
        m.header.stamp = stamp
        m.ns, m.id, m.type, m.action = ns, mid, kind, Marker.ADD
        m.scale.x, m.scale.y, m.scale.z = scale
        rgb = [int(colour[k:k + 2], 16) / 255 for k in (1, 3, 5)]
        m.color = ColorRGBA(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0)
        m.pose.orientation.w = 1.0
        return m

    by_id = {r['id']: r for r in view['robots']}
    for r in view['robots']:
        colour = PALETTE[r['id'] % len(PALETTE)]
        body = marker('robots', r['id'], Marker.CYLINDER, colour, (0.07, 0.07, 0.03))
        body.pose.position.x, body.pose.position.y = r['x'], r['y']
        array.markers.append(body)
        arrow = marker('headings', r['id'], Marker.ARROW, colour, (0.01, 0.02, 0.02))
        arrow.points = [Point(x=r['x'], y=r['y']),
                        Point(x=r['x'] + 0.06 * np.cos(r['heading']), y=r['y'] + 0.06 * np.sin(r['heading']))]
        array.markers.append(arrow)
        if 'intermediate' in r:
            cross = marker('intermediate', r['id'], Marker.SPHERE, colour, (0.02, 0.02, 0.02))
            cross.pose.position.x, cross.pose.position.y = r['intermediate']
            array.markers.append(cross)
    for i, (x, y) in enumerate(view.get('desired', [])):
        goal = marker('desired', i, Marker.CUBE, PALETTE[i % len(PALETTE)], (0.03, 0.03, 0.005))
        goal.color.a = 0.5
        goal.pose.position.x, goal.pose.position.y = x, y
        array.markers.append(goal)
    lines = marker('edges', 0, Marker.LINE_LIST, '#999999', (0.005, 0.0, 0.0))
    for i, j in view.get('edges', []):
        if i in by_id and j in by_id:
            lines.points += [Point(x=by_id[i]['x'], y=by_id[i]['y']), Point(x=by_id[j]['x'], y=by_id[j]['y'])]
    array.markers.append(lines)
    return array


def page() -> str:
    """The view's HTML page (web/view.html, with the palette filled in)."""
    text = (Path(__file__).parent / 'web' / 'view.html').read_text()
    return text.replace('__PALETTE__', json.dumps(PALETTE))


class LiveViewNode(Node):
    """Markers and a local web page of the running formation."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__('iocs_view', **{**NODE_DEFAULTS, **node_kwargs})
        d = ParameterDescriptor
        self.declare_parameter('port', 8765, d(description='HTTP port on 127.0.0.1 (0: any free port)'))
        self.declare_parameter('rate', 10.0, d(description='marker rate [Hz]'))
        self.declare_parameter('trail', 400, d(description='trail length [ticks]'))
        self.trail = int(self.get_parameter('trail').value)
        self.formation: Formation | None = None
        self.goal_stamp_ns = 0
        self.dt = 0.02
        self.arena: tuple[float, float] | None = None
        self.poses: dict[int, np.ndarray] = {}
        self.states: dict[int, tuple[int, np.ndarray]] = {}
        self.trails: dict[int, deque] = {}
        self.tick: int | None = None
        self.lock = threading.Lock()
        self.create_subscription(FormationGoal, names.GOAL_TOPIC, self._on_goal, qos.GOAL_QOS)
        self.create_subscription(String, names.SCENARIO_TOPIC, self._on_scenario, qos.GOAL_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, MARKER_TOPIC, 10)
        self.create_timer(1.0 / float(self.get_parameter('rate').value), self._publish_markers)
        node = self
        page_bytes = page().encode()

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 (http.server's name)
                if self.path.split('?')[0] in ('/', '/index.html'):
                    body, kind = page_bytes, 'text/html; charset=utf-8'
                elif self.path.split('?')[0] == '/scene.json':
                    body, kind = json.dumps(node.current_scene()).encode(), 'application/json'
                else:
                    self.send_error(404)
                    return
                self.send_response(200)
                self.send_header('Content-Type', kind)
                self.send_header('Content-Length', str(len(body)))
                self.send_header('Cache-Control', 'no-store')
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: Any) -> None:
                pass

        try:
            self.server = ThreadingHTTPServer(('127.0.0.1', int(self.get_parameter('port').value)), Handler)
        except OSError as exc:
            raise ValueError(f'cannot serve the live view on port {self.get_parameter("port").value}: {exc}') from None
        self.port = self.server.server_address[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()
        self.get_logger().info(f'live view on http://127.0.0.1:{self.port}/ ; markers on {MARKER_TOPIC}')

    def _on_scenario(self, msg: String) -> None:
        try:
            sc = scenario_from_yaml(msg.data)
        except ScenarioError:
            return
        self.arena = (sc.arena.width, sc.arena.height)

    def _on_goal(self, msg: FormationGoal) -> None:
        try:
            formation = msg_to_formation(msg)
        except ValueError as exc:
            self.get_logger().error(f'invalid goal: {exc}')
            return
        first = self.formation is None
        with self.lock:
            self.formation = formation
            self.goal_stamp_ns = stamp_to_ns(msg.header.stamp)
            self.dt = msg.dt
        if first:
            pose_qos = qos.subscriber_qos('free')  # best effort, newest: matches any pose source
            for i in range(formation.num_agents):
                self.create_subscription(PoseStamped, names.pose_topic(i), lambda m, i=i: self._on_pose(i, m), pose_qos)
                self.create_subscription(AgentState, names.state_topic(i), lambda m, i=i: self._on_state(i, m),
                                         pose_qos)

    def _on_pose(self, agent: int, msg: PoseStamped) -> None:
        try:
            pose = msg_to_pose(msg)
        except ValueError:
            return
        tick = tick_of_stamp(stamp_to_ns(msg.header.stamp), self.goal_stamp_ns, self.dt)
        with self.lock:
            self.poses[agent] = pose
            self.trails.setdefault(agent, deque(maxlen=self.trail)).append((float(pose[0]), float(pose[1])))
            self.tick = max(self.tick or 0, tick)

    def _on_state(self, agent: int, msg: AgentState) -> None:
        with self.lock:
            self.states[agent] = (msg.tick, np.array([msg.intermediate_point.x, msg.intermediate_point.y]))

    def current_scene(self) -> dict[str, Any]:
        with self.lock:
            return scene(self.formation, dict(self.poses), dict(self.states), {k: list(v) for k, v in
                                                                                self.trails.items()},
                         self.arena, self.tick)

    def _publish_markers(self) -> None:
        view = self.current_scene()
        if view['robots']:
            self.marker_pub.publish(markers(view, self.get_clock().now().to_msg()))

    def shutdown(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def main(args: list[str] | None = None) -> int:
    """``iocs view`` / ``python -m iocs_bringup.live --ros-args -p port:=8765``."""
    return run_node(LiveViewNode, 'iocs-view', args)


if __name__ == '__main__':
    sys.exit(main())

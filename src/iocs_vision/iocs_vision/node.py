"""The vision node (camera -> marker poses) and the rendered camera of the simulation loop.

VisionNode parameters:
    scenario_file (str): number of agents, metres per pixel and arena (the ideal top-view camera
        of the paper's scenarios) unless ``calibration_file`` is given. Required.
    calibration_file (str, default ''): a floor calibration YAML (calibration.load_calibration).
    detector (str, orb|aruco, default orb); marker_size_px (int, default 0: the robot's body
        diameter in the image, from the scenario's ``robot.body_radius``; 40 px without one).
    view_margin (float, m, default 0): the ideal camera sees this much floor beyond the arena.
    source (str, default 'topic'): 'topic' (sensor_msgs/Image on ``image_topic``), a camera index
        ('0'), or a video file / URL for cv2.VideoCapture (a file plays at its frame rate and is
        reopened at its end, as is a camera that stops).
    calibration_file may carry the lens (camera_matrix, distortion, image_size: iocs-calibrate
        --chessboard): detections are undistorted before the floor homography, and frames of
        another size are refused.
    debug_image (bool, default false): publish every frame with the detections drawn (bgr8) on
        ``/vision/debug_image`` (rqt_image_view, Foxglove).
    image_topic (str, default /camera/image_raw); image_reliability (reliable|best_effort, default
        reliable: see :func:`image_qos`).

Publishes ``/agent_<i>/pose`` (world frame, metres, stamped with the frame's time) for every marker
found in a frame (a lost marker gets no pose), and ``/vision/diagnostics`` (found/lost per agent,
processing latency, detections dropped as ambiguous). Bad frames and a camera that stops are
logged and the node keeps running.
In a lock-step run (the scenario's ``run.mode``) every frame is processed and a marker that is not
found gets a "lost" message (frame ``lost``, see :func:`iocs_agent.conversions.lost_pose_msg`), so
that the agents can finish the tick (a robot that is not seen stops for it).

RenderedCameraNode renders frames from the simulator's ground-truth poses (``/sim/truth/agent_<i>/pose``)
and publishes them on ``/camera/image_raw`` (mono8), stamped with the poses' time. In a lock-step
run every tick is rendered, with noise drawn from a generator seeded by the tick, so that a run
through the camera is the same run after run.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from iocs_agent import names, qos
from iocs_agent.conversions import lost_pose_msg, msg_to_pose, ns_to_stamp, pose_to_msg, stamp_to_ns
from iocs_agent.nearby import NearbyPublishers
from iocs_agent.scenario import Scenario, load_scenario
from iocs_agent.spin import NODE_DEFAULTS, run_node
from iocs_vision.calibration import FloorCalibration, load_calibration
from iocs_vision.detect import ArucoDetector, OrbDetector, check_frame
from iocs_vision.markers import aruco_template, orb_template
from iocs_vision.render import Look, annotate, render

IMAGE_TOPIC = names.CAMERA_IMAGE
DEBUG_IMAGE_TOPIC = '/vision/debug_image'
# Lock-step: one frame in flight (the simulator waits for the commands of the frame's tick), none dropped;
# latched, so that a vision node that matches after tick 0 was rendered still gets it (else the run
# waits for tick 0's poses for ever).
LOCKSTEP_IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)


DEFAULT_MARKER_PX = 40  # marker side when neither the parameter nor the robot's body size gives one


def scenario_camera(arena: Any, metres_per_pixel: float, margin: float) -> tuple[FloorCalibration, tuple[int, int]]:
    """The ideal camera of a scenario and its image size (width, height) [px].

    It looks straight down at the paper's scale (``metres_per_pixel``) and sees ``margin`` [m] of
    floor beyond each edge of the arena (the image grows; the scale stays).
    """
    if margin < 0:
        raise ValueError(f'view margin must be >= 0 m, got {margin}')
    margin_px = int(round(margin / metres_per_pixel))
    size = (int(round(arena.width / metres_per_pixel)) + 2 * margin_px,
            int(round(arena.height / metres_per_pixel)) + 2 * margin_px)
    low = -margin_px * metres_per_pixel
    return FloorCalibration.for_view((low, low), (low + size[0] * metres_per_pixel, low + size[1] * metres_per_pixel),
                                     *size), size


def marker_side_px(requested: int, scenario: Scenario, calibration: FloorCalibration) -> int:
    """The marker side in the image [px]: ``requested`` if > 0, else the robot's body diameter as
    seen at the arena's centre (a marker covers the robot's top), else DEFAULT_MARKER_PX."""
    if requested > 0:
        return int(requested)
    if scenario.body_radius > 0:
        centre = (scenario.arena.width / 2, scenario.arena.height / 2)
        return max(16, int(round(calibration.length_in_pixels(2.0 * scenario.body_radius, centre))))
    return DEFAULT_MARKER_PX


def image_qos(reliability: str) -> QoSProfile:
    """QoS of camera frames: newest only (depth 1: a slow detector skips frames, never lags behind).

    Reliable by default: frames over Fast DDS's 512 kB shared-memory segment travel as UDP
    fragments, and best effort then lost 56 % of 571 kB frames at 50 Hz here (reliable: none, but
    p95 latency 18 ms against 3 ms under 512 kB; ``bench/image_transport.py``). best_effort
    matches camera drivers that publish with sensor-data QoS.
    """
    policies = {'reliable': ReliabilityPolicy.RELIABLE, 'best_effort': ReliabilityPolicy.BEST_EFFORT}
    if reliability not in policies:
        raise ValueError(f"image_reliability must be reliable or best_effort, got {reliability!r}")
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=policies[reliability])


def image_to_array(msg: Image) -> np.ndarray:
    """A sensor_msgs/Image (mono8, bgr8 or rgb8) as a numpy array; ValueError otherwise."""
    channels = {'mono8': 1, 'bgr8': 3, 'rgb8': 3}.get(msg.encoding)
    if channels is None:
        raise ValueError(f'unsupported image encoding {msg.encoding!r} (mono8, bgr8, rgb8)')
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if msg.height * msg.step != data.size or msg.step < msg.width * channels:
        raise ValueError(f'image of {msg.width}x{msg.height} with step {msg.step} has {data.size} bytes')
    rows = data.reshape(msg.height, msg.step)[:, :msg.width * channels]
    image = rows.reshape(msg.height, msg.width, channels) if channels > 1 else rows
    return image[..., ::-1].copy() if msg.encoding == 'rgb8' else image


def array_to_image(frame: np.ndarray, stamp_ns: int) -> Image:
    """A sensor_msgs/Image of a grey (mono8) or BGR (bgr8) uint8 frame."""
    msg = Image()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = 'camera'
    msg.height, msg.width = frame.shape[:2]
    msg.encoding = 'mono8' if frame.ndim == 2 else 'bgr8'
    msg.step = msg.width * (1 if frame.ndim == 2 else 3)
    msg.data = frame.tobytes()
    return msg


class VisionNode(Node):
    """Marker poses from a top-view camera."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__('iocs_vision', **{**NODE_DEFAULTS, **node_kwargs})
        d = ParameterDescriptor
        self.declare_parameter('scenario_file', '', d(description='scenario YAML (agents, scale)'))
        self.declare_parameter('calibration_file', '', d(description='floor calibration YAML'))
        self.declare_parameter('detector', 'orb', d(description='orb or aruco'))
        self.declare_parameter('marker_size_px', 0, d(description="marker side in the image [px]; 0: the robot's "
                                                                  'body diameter'))
        self.declare_parameter('source', 'topic', d(description="'topic', a camera index, or a video file/URL"))
        self.declare_parameter('image_topic', IMAGE_TOPIC, d(description='sensor_msgs/Image input'))
        self.declare_parameter('image_reliability', 'reliable', d(
            description='QoS of the image subscription: reliable (large frames survive) or best_effort '
                        '(to match a camera driver publishing sensor-data QoS)'))
        self.declare_parameter('view_margin', 0.0, d(description='ideal camera: floor seen beyond the arena [m]'))
        self.declare_parameter('debug_image', False, d(description=f'publish annotated frames on {DEBUG_IMAGE_TOPIC}'))
        path = str(self.get_parameter('scenario_file').value)
        if not path:
            raise ValueError('parameter scenario_file is not set')
        sc = load_scenario(path)
        self.n = sc.num_agents
        self.lockstep = sc.run.mode == 'lockstep'
        cal_file = str(self.get_parameter('calibration_file').value)
        margin = float(self.get_parameter('view_margin').value)
        self.calibration = (load_calibration(cal_file) if cal_file
                            else scenario_camera(sc.arena, sc.metres_per_pixel, margin)[0])
        size = self.marker_size_px = marker_side_px(int(self.get_parameter('marker_size_px').value), sc,
                                                    self.calibration)
        kind = str(self.get_parameter('detector').value)
        if kind == 'orb':
            self.detector: Any = OrbDetector(self.n, size)
            self.detector.prepare()
        elif kind == 'aruco':
            self.detector = ArucoDetector(self.n)
        else:
            raise ValueError(f"detector must be orb or aruco, got {kind!r}")
        self.pose_pubs = [self.create_publisher(PoseStamped, names.pose_topic(i), qos.publisher_qos(sc.run.mode))
                          for i in range(self.n)]
        self.nearby = NearbyPublishers(self, sc)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.VISION_DIAGNOSTICS, 10)
        self.debug_pub = (self.create_publisher(Image, DEBUG_IMAGE_TOPIC, image_qos('reliable'))
                          if self.get_parameter('debug_image').value else None)
        self.predictions: dict[int, tuple[float, float]] = {}
        self.found_count = np.zeros(self.n, dtype=int)
        self.frames = 0
        self._reported_frames = 0
        self._reported_found = np.zeros(self.n, dtype=int)
        self.latency_ms = float('nan')
        self._stop = threading.Event()
        source = str(self.get_parameter('source').value)
        # With frames from a topic: the number of its publishers, checked every second. Two cameras (or
        # a stray replay) on one topic would interleave their frames and send poses of either scene.
        self.image_topic = str(self.get_parameter('image_topic').value) if source == 'topic' else ''
        self.image_publishers = 0
        self.image_conflict = False
        if source == 'topic':
            self.create_subscription(Image, self.image_topic, self._on_image,
                                     LOCKSTEP_IMAGE_QOS if self.lockstep
                                     else image_qos(str(self.get_parameter('image_reliability').value)))
        else:
            self._capture = threading.Thread(target=self._capture_loop, args=(source,), daemon=True)
            self._capture.start()
        self.create_timer(1.0, self._diagnostics)
        self.get_logger().info(f'{kind} detector for {self.n} agents, {size} px markers, source {source}')

    def process(self, frame: np.ndarray, stamp_ns: int) -> dict[int, np.ndarray]:
        """Detect, convert to the world frame and publish; returns the world poses found."""
        start = time.perf_counter()
        try:
            frame = check_frame(frame, self.calibration.image_size)
        except ValueError as exc:
            self.get_logger().error(f'bad frame: {exc}', throttle_duration_sec=5.0)
            return {}
        # Frames of more than one camera: nothing is found (free-running, the robots stop on stale poses;
        # lock-step, every robot is reported lost and commands a stop).
        hits = {} if self.image_conflict else self.detector.detect(frame, self.predictions)
        self.predictions = {i: (h.u, h.v) for i, h in hits.items()}
        poses = {agent: self.calibration.pose_to_world(hit.u, hit.v, hit.heading) for agent, hit in hits.items()}
        if self.nearby.enabled:  # the robots seen in this frame, before their poses
            table = np.zeros((self.n, 3))
            seen = np.zeros(self.n, dtype=bool)
            for agent, pose in poses.items():
                table[agent], seen[agent] = pose, True
            self.nearby.publish(table, stamp_ns, seen)
        for agent, pose in poses.items():
            self.pose_pubs[agent].publish(pose_to_msg(pose, stamp_ns))
            self.found_count[agent] += 1
        if self.lockstep:
            for agent in set(range(self.n)) - set(hits):
                self.pose_pubs[agent].publish(lost_pose_msg(stamp_ns))
        self.frames += 1
        self.latency_ms = (time.perf_counter() - start) * 1e3
        if self.debug_pub is not None:
            self.debug_pub.publish(array_to_image(annotate(frame, hits, self.marker_size_px, self.n), stamp_ns))
        return poses

    def _on_image(self, msg: Image) -> None:
        try:
            frame = image_to_array(msg)
        except ValueError as exc:
            self.get_logger().error(f'bad image: {exc}', throttle_duration_sec=5.0)
            return
        self.process(frame, stamp_to_ns(msg.header.stamp))

    def _capture_loop(self, source: str) -> None:
        import cv2

        target: int | str = int(source) if source.isdigit() else source
        while not self._stop.is_set():
            capture = cv2.VideoCapture(target)
            if not capture.isOpened():
                self.get_logger().error(f'cannot open camera/video {source!r}; retrying in 2 s',
                                        throttle_duration_sec=10.0)
                self._stop.wait(2.0)
                continue
            # A video file is played at its own frame rate (a camera or a stream paces itself).
            fps = capture.get(cv2.CAP_PROP_FPS) if Path(source).is_file() else 0.0
            period = 1.0 / fps if fps and fps > 0 else 0.0
            next_frame = time.monotonic()
            while not self._stop.is_set():
                ok, frame = capture.read()
                if not ok:
                    self.get_logger().error(f'camera/video {source!r} stopped delivering frames; reopening')
                    break
                self.process(frame, self.get_clock().now().nanoseconds)
                if period:
                    next_frame += period
                    self._stop.wait(max(0.0, next_frame - time.monotonic()))
            capture.release()
            self._stop.wait(1.0)

    def check_image_publishers(self) -> None:
        """Stop sending poses while the image topic has more than one publisher, and say so."""
        if not self.image_topic:
            return
        self.image_publishers = self.count_publishers(self.image_topic)
        conflict = self.image_publishers > 1
        if conflict and not self.image_conflict:
            names_ = sorted(f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                            for i in self.get_publishers_info_by_topic(self.image_topic))
            self.get_logger().error(f'{self.image_publishers} publishers on {self.image_topic} ({", ".join(names_)}): '
                                    'frames of two sources would mix; no poses until one is left')
        elif self.image_conflict and not conflict:
            self.get_logger().info(f'one publisher on {self.image_topic} again: poses resume')
        self.image_conflict = conflict

    def _diagnostics(self) -> None:
        self.check_image_publishers()
        frames = self.frames - self._reported_frames
        found = self.found_count - self._reported_found
        self._reported_frames, self._reported_found = self.frames, self.found_count.copy()
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name='iocs_vision',
                                  message=f'{self.frames} frames, {frames} in the last period')
        # Detections dropped as ambiguous (identity not clear, two robots on one marker, one robot
        # at two places), counted since the start: each is a pose not sent rather than maybe wrong.
        dropped = [KeyValue(key=f'dropped_{reason}', value=str(count))
                   for reason, count in sorted(self.detector.dropped.items())]
        values = [KeyValue(key='latency_ms', value=f'{self.latency_ms:.2f}'),
                  KeyValue(key='frames', value=str(frames)), *dropped]
        if self.image_topic:  # frames from a topic: how many publish there (more than one: no poses)
            values.append(KeyValue(key='image_publishers', value=str(self.image_publishers)))
        values += [KeyValue(key=f'agent_{i}', value='found' if i in self.predictions else 'lost')
                   for i in range(self.n)]
        values += [KeyValue(key=f'agent_{i}_found_fraction', value=f'{found[i] / max(frames, 1):.3f}')
                   for i in range(self.n)]
        status.values = values
        if len(self.predictions) < self.n:
            status.level = DiagnosticStatus.WARN
        if self.image_conflict:
            status.level = DiagnosticStatus.ERROR
            status.message += f'; {self.image_publishers} publishers on {self.image_topic}: no poses sent'
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    def shutdown(self) -> None:
        """Stop reading the camera (the capture thread ends within one frame or retry wait)."""
        self._stop.set()
        capture = getattr(self, '_capture', None)
        if capture is not None and capture is not threading.current_thread():
            capture.join(timeout=3.0)

    def destroy_node(self) -> None:
        self.shutdown()
        super().destroy_node()


class RenderedCameraNode(Node):
    """Frames of the simulator's true poses: markers on the robots, noise, blur, lighting.

    A frame is drawn once the poses of every robot with one stamp are in (the simulator publishes
    all robots of a tick with the tick's stamp).
    """

    MAX_PENDING = 50  # incomplete stamps kept

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__('iocs_camera', **{**NODE_DEFAULTS, **node_kwargs})
        d = ParameterDescriptor
        self.declare_parameter('scenario_file', '', d(description='scenario YAML'))
        self.declare_parameter('detector', 'orb', d(description='which markers to draw: orb or aruco'))
        self.declare_parameter('marker_size_px', 0, d(description="marker side [px]; 0: the robot's body diameter"))
        self.declare_parameter('noise', 4.0, d(description='Gaussian noise sigma [grey levels]'))
        self.declare_parameter('blur', 0, d(description='motion blur kernel [px]'))
        self.declare_parameter('gradient', 30.0, d(description='lighting gradient across the frame'))
        self.declare_parameter('view_margin', 0.0, d(description='floor seen beyond the arena [m]'))
        sc = load_scenario(str(self.get_parameter('scenario_file').value))
        self.n = sc.num_agents
        self.lockstep = sc.run.mode == 'lockstep'
        self.dt = sc.control.dt
        self.calibration, self.size = scenario_camera(sc.arena, sc.metres_per_pixel,
                                                      float(self.get_parameter('view_margin').value))
        size = self.marker_size_px = marker_side_px(int(self.get_parameter('marker_size_px').value), sc,
                                                    self.calibration)
        make = orb_template if self.get_parameter('detector').value == 'orb' else aruco_template
        self.templates = [make(i, size) for i in range(self.n)]
        self.look = Look(noise=float(self.get_parameter('noise').value), blur=int(self.get_parameter('blur').value),
                         gradient=float(self.get_parameter('gradient').value))
        self.rng = np.random.default_rng(0)
        width, height = self.size
        # A bank of noise images, each used at a random shift: fresh noise per frame costs ~10 ms.
        self.noise_bank = (self.rng.normal(0.0, self.look.noise, (4, 2 * height, 2 * width)).astype(np.float32)
                           if self.look.noise > 0 else None)
        self.frames = 0
        self.pending: dict[int, dict[int, np.ndarray]] = {}
        self.image_pub = self.create_publisher(Image, IMAGE_TOPIC,
                                               LOCKSTEP_IMAGE_QOS if self.lockstep else image_qos('reliable'))
        for i in range(self.n):
            self.create_subscription(PoseStamped, names.truth_topic(i), lambda m, i=i: self._on_truth(i, m),
                                     qos.subscriber_qos(sc.run.mode) if self.lockstep else qos.publisher_qos('free'))

    def _on_truth(self, agent: int, msg: PoseStamped) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        slot = self.pending.setdefault(stamp, {})
        slot[agent] = msg_to_pose(msg)
        if len(self.pending) > self.MAX_PENDING:  # stamps that never complete (a robot's pose is missing)
            del self.pending[min(self.pending)]
        if len(slot) == self.n:
            for old in [s for s in self.pending if s <= stamp]:
                del self.pending[old]
            poses = np.array([slot[i] for i in range(self.n)])
            if self.lockstep:  # the same frame for the same tick, run after run
                self.rng = np.random.default_rng(round(stamp / (self.dt * 1e9)))
            frame, _ = render(poses, self.templates, self.calibration, self.size, self.look, self.rng,
                              noise_field=self._noise())
            self.image_pub.publish(array_to_image(frame, stamp))
            self.frames += 1

    def _noise(self) -> np.ndarray | None:
        if self.noise_bank is None:
            return None
        width, height = self.size
        k, dy, dx = (int(self.rng.integers(len(self.noise_bank))), int(self.rng.integers(height)),
                     int(self.rng.integers(width)))
        return self.noise_bank[k, dy:dy + height, dx:dx + width]


def main(args: list[str] | None = None) -> int:
    """``python -m iocs_vision.node --ros-args -p scenario_file:=FILE [-p source:=0]``."""
    return run_node(VisionNode, 'iocs-vision', args)


def camera_main(args: list[str] | None = None) -> int:
    """``python -m iocs_vision.camera --ros-args -p scenario_file:=FILE``."""
    return run_node(RenderedCameraNode, 'iocs-camera', args)


if __name__ == '__main__':
    sys.exit(main())

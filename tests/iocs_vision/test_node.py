"""The vision node with real rclpy: frames in, world poses out; the rendered camera; bad frames."""


import numpy as np
import pytest
import rclpy
from conftest import SCENARIOS, spin_until
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image

from iocs_agent import names, qos
from iocs_agent.conversions import msg_to_pose, pose_to_msg
from iocs_agent.scenario import load_scenario
from iocs_vision.calibration import FloorCalibration, distort_pixels
from iocs_vision.config import load_camera_config
from iocs_vision.evaluation import Condition, lens, photograph, printed_markers
from iocs_vision.markers import main as markers_main
from iocs_vision.markers import orb_template
from iocs_vision.node import (
    DEBUG_IMAGE_TOPIC,
    IMAGE_TOPIC,
    LOCKSTEP_IMAGE_QOS,
    RenderedCameraNode,
    VisionNode,
    array_to_image,
    image_to_array,
)
from iocs_vision.render import Look, render

POSES = np.array([[0.4, 0.4, 0.3], [1.0, 0.8, -2.0], [1.2, 0.3, 1.5], [0.5, 0.9, 3.0]])


@pytest.fixture
def graph(domain_id):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    nodes = []
    executor = SingleThreadedExecutor(context=ctx)
    yield ctx, nodes, executor
    executor.shutdown()
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown(context=ctx)



def test_vision_node_turns_frames_into_world_poses(graph):
    ctx, nodes, executor = graph
    scenario = str(SCENARIOS / 'paper_static.yaml')
    vision = VisionNode(context=ctx, parameter_overrides=[Parameter('scenario_file', value=scenario),
                                                          Parameter('debug_image', value=True)])
    feeder = rclpy.create_node('feeder', context=ctx)
    nodes += [vision, feeder]
    executor.add_node(vision)
    executor.add_node(feeder)
    assert vision.marker_size_px == 30  # the e-puck's 74 mm body at 2.5 mm/px
    debug = []
    feeder.create_subscription(Image, DEBUG_IMAGE_TOPIC, debug.append, 10)
    got = {}
    for i in range(4):
        feeder.create_subscription(PoseStamped, names.pose_topic(i), lambda m, i=i: got.__setitem__(i, m), 10)
    image_pub = feeder.create_publisher(Image, IMAGE_TOPIC, LOCKSTEP_IMAGE_QOS)  # paper_static is lock-step
    frame, _ = render(POSES, [orb_template(i, 30) for i in range(4)], FloorCalibration.for_arena(640, 480, 0.0025),
                      look=Look(noise=4), rng=np.random.default_rng(1))
    stamp = 123_456_789_000
    assert spin_until(executor, lambda: (image_pub.publish(array_to_image(frame, stamp)) or True) and len(got) == 4)
    for i, msg in got.items():
        pose = msg_to_pose(msg)
        assert pose[:2] == pytest.approx(POSES[i, :2], abs=0.004)  # 1.6 px
        assert abs(np.remainder(pose[2] - POSES[i, 2] + np.pi, 2 * np.pi) - np.pi) < 0.1  # 30 px: p95 0.045
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp
        assert msg.header.frame_id == 'world'
    # The debug image draws each detection: green around every marker.
    assert spin_until(executor, lambda: bool(debug))
    annotated = image_to_array(debug[-1])
    assert debug[-1].encoding == 'bgr8' and annotated.shape == (480, 640, 3)
    calibration = FloorCalibration.for_arena(640, 480, 0.0025)
    for pose in POSES:
        u, v = calibration.to_pixels(pose[:2])
        patch = annotated[int(v) - 30:int(v) + 30, int(u) - 30:int(u) + 30]
        assert np.any((patch[..., 1] > 150) & (patch[..., 0] < 50) & (patch[..., 2] < 50))
    # Bad frames are logged and skipped; the node keeps going.
    bad = Image(height=10, width=10, encoding='mono16', step=20, data=bytes(200))
    image_pub.publish(bad)
    broken = array_to_image(frame, stamp)
    broken.data = bytes(10)
    image_pub.publish(broken)
    frames = vision.frames
    assert spin_until(executor, lambda: (image_pub.publish(array_to_image(frame, stamp + 1)) or True)
                      and vision.frames > frames)


def test_vision_node_undistorts_with_the_lens_of_its_camera_file(graph, tmp_path):
    # A webcam-like barrel lens (evaluation.lens, k1 = -0.25); the camera file names a calibration
    # that carries the intrinsics; the frame is the printed markers photographed through that lens.
    ctx, nodes, executor = graph
    size = (640, 480)
    matrix, coeffs = lens(size, -0.25)
    ideal = FloorCalibration.for_arena(*size, 0.0025)  # the camera behind the lens: 2.5 mm/px
    world = np.array([[x, y] for x in (0.1, 0.8, 1.5) for y in (0.1, 0.6, 1.1)])
    seen = distort_pixels(ideal.to_pixels(world), matrix, coeffs)  # surveyed on the distorted image
    (tmp_path / 'lens_floor.yaml').write_text(
        f'pixels: {seen.tolist()}\nworld: {world.tolist()}\ncamera_matrix: {matrix.tolist()}\n'
        f'distortion: {coeffs.tolist()}\nimage_size: [640, 480]\n')
    (tmp_path / 'camera.yaml').write_text('detector: orb\nsource: topic\ncalibration_file: lens_floor.yaml\n')
    camera = load_camera_config(tmp_path / 'camera.yaml')
    assert markers_main(['--agents', '4', '--output', str(tmp_path / 'markers')]) == 0
    prints = printed_markers(tmp_path / 'markers', 'orb', 4, 50.0)
    poses = np.array([[0.25, 0.2, 0.3], [1.35, 1.0, -2.0], [1.3, 0.25, 1.5], [0.3, 0.95, 3.0]])  # towards the corners
    pixel_poses = np.array([[*ideal.pose_to_pixels(pose), 30.0] for pose in poses])  # ideal image, 30 px
    frame, truth = photograph(prints, pixel_poses, Condition('lens', noise=3.0, distortion=-0.25, scale_jitter=0.0),
                              np.random.default_rng(6), size)
    assert np.hypot(*(truth[:, :2] - pixel_poses[:, :2]).T).max() > 8  # the lens moves the markers
    vision = VisionNode(context=ctx, parameter_overrides=[
        Parameter('scenario_file', value=str(SCENARIOS / 'paper_static.yaml')),
        *(Parameter(name, value=value) for name, value in camera.vision_parameters().items())])
    feeder = rclpy.create_node('feeder', context=ctx)
    nodes += [vision, feeder]
    executor.add_node(vision)
    executor.add_node(feeder)
    assert vision.calibration.camera_matrix is not None and vision.marker_size_px == 30
    got = {}
    for i in range(4):
        feeder.create_subscription(PoseStamped, names.pose_topic(i), lambda m, i=i: got.__setitem__(i, m), 10)
    image_pub = feeder.create_publisher(Image, IMAGE_TOPIC, LOCKSTEP_IMAGE_QOS)  # paper_static is lock-step
    assert spin_until(executor, lambda: (image_pub.publish(array_to_image(frame, 7)) or True) and len(got) == 4)
    flat = FloorCalibration.from_points(seen, world)  # the same survey without the lens
    worst_without_lens = 0.0
    for i, msg in got.items():
        pose = msg_to_pose(msg)
        assert pose[:2] == pytest.approx(poses[i, :2], abs=0.002)  # 0.8 px
        assert abs(np.remainder(pose[2] - poses[i, 2] + np.pi, 2 * np.pi) - np.pi) < 0.05
        worst_without_lens = max(worst_without_lens, float(np.hypot(*(flat.to_world(truth[i, :2]) - poses[i, :2]))))
    assert worst_without_lens > 0.01  # without undistortion the same frame would be centimetres off
    # A frame of another size than the lens was calibrated for is refused, not misread.
    frames = vision.frames
    assert vision.process(np.zeros((240, 320), dtype=np.uint8), 8) == {} and vision.frames == frames
    assert set(vision.process(frame, 9)) == {0, 1, 2, 3} and vision.frames == frames + 1


def test_rendered_camera_draws_the_true_poses(graph):
    ctx, nodes, executor = graph
    scenario = str(SCENARIOS / 'paper_static.yaml')
    camera = RenderedCameraNode(context=ctx, parameter_overrides=[Parameter('scenario_file', value=scenario)])
    feeder = rclpy.create_node('feeder', context=ctx)
    nodes += [camera, feeder]
    executor.add_node(camera)
    executor.add_node(feeder)
    images = []
    feeder.create_subscription(Image, IMAGE_TOPIC, images.append, 10)
    mode = load_scenario(scenario).run.mode  # the camera subscribes with the scenario's QoS, as the sim publishes
    pubs = [feeder.create_publisher(PoseStamped, names.truth_topic(i), qos.publisher_qos(mode)) for i in range(4)]

    def publish():
        for i, pub in enumerate(pubs):
            pub.publish(pose_to_msg(POSES[i], 5_000_000))
        return True
    assert spin_until(executor, lambda: publish() and images)
    frame = image_to_array(images[0])
    assert frame.shape == (480, 640) and images[0].header.stamp.nanosec == 5_000_000
    u, v = FloorCalibration.for_arena(640, 480, 0.0025).to_pixels(POSES[0, :2])
    assert frame[int(v) - 25:int(v) + 25, int(u) - 25:int(u) + 25].std() > 40  # a marker is drawn there


def test_image_conversion_refuses_bad_images():
    with pytest.raises(ValueError, match='encoding'):
        image_to_array(Image(height=1, width=1, encoding='32FC1', step=4, data=bytes(4)))
    with pytest.raises(ValueError, match='bytes'):
        image_to_array(Image(height=2, width=2, encoding='mono8', step=2, data=bytes(3)))
    rgb = Image(height=1, width=2, encoding='rgb8', step=6, data=bytes([1, 2, 3, 4, 5, 6]))
    assert image_to_array(rgb).tolist() == [[[3, 2, 1], [6, 5, 4]]]


def test_vision_node_reads_a_video_file_and_survives_its_end(graph, tmp_path):
    import cv2

    ctx, nodes, executor = graph
    video = tmp_path / 'arena.avi'
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*'MJPG'), 25.0, (640, 480))
    assert writer.isOpened()
    templates = [orb_template(i, 30) for i in range(4)]
    for _ in range(10):
        frame, _ = render(POSES, templates, FloorCalibration.for_arena(640, 480, 0.0025), look=Look(noise=2),
                          rng=np.random.default_rng(1))
        writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
    writer.release()
    vision = VisionNode(context=ctx, parameter_overrides=[
        Parameter('scenario_file', value=str(SCENARIOS / 'paper_static.yaml')), Parameter('source', value=str(video))])
    listener = rclpy.create_node('listener', context=ctx)
    nodes += [vision, listener]
    executor.add_node(vision)
    executor.add_node(listener)
    got = []
    listener.create_subscription(PoseStamped, names.pose_topic(2), got.append, 100)
    # The file ends after 10 frames; the node reopens it and keeps publishing.
    assert spin_until(executor, lambda: vision.frames > 25 and len(got) > 20, seconds=20)
    assert msg_to_pose(got[-1])[:2] == pytest.approx(POSES[2, :2], abs=0.004)


def test_vision_node_keeps_running_when_the_camera_cannot_be_opened(graph, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray

    ctx, nodes, executor = graph
    vision = VisionNode(context=ctx, parameter_overrides=[
        Parameter('scenario_file', value=str(SCENARIOS / 'paper_static.yaml')),
        Parameter('source', value=str(tmp_path / 'no-such-camera.avi'))])
    listener = rclpy.create_node('listener', context=ctx)
    nodes += [vision, listener]
    executor.add_node(vision)
    executor.add_node(listener)
    diagnostics = []
    listener.create_subscription(DiagnosticArray, names.VISION_DIAGNOSTICS, diagnostics.append, 10)
    assert spin_until(executor, lambda: len(diagnostics) >= 2, seconds=10)
    status = diagnostics[-1].status[0]
    assert status.message.startswith('0 frames') and status.level == status.WARN
    assert {kv.key: kv.value for kv in status.values}['agent_0'] == 'lost'


def test_two_publishers_on_the_image_topic_stop_the_poses_until_one_is_left(graph):
    ctx, nodes, executor = graph
    vision = VisionNode(context=ctx, parameter_overrides=[
        Parameter('scenario_file', value=str(SCENARIOS / 'epuck_static.yaml'))])  # free-running
    feeder, stray = rclpy.create_node('feeder', context=ctx), rclpy.create_node('stray', context=ctx)
    nodes += [vision, feeder, stray]
    for node in nodes:
        executor.add_node(node)
    got = []
    for i in range(4):
        feeder.create_subscription(PoseStamped, names.pose_topic(i), got.append, 10)
    image_pub = feeder.create_publisher(Image, IMAGE_TOPIC, 10)
    stray_pub = stray.create_publisher(Image, IMAGE_TOPIC, 10)
    sc = load_scenario(SCENARIOS / 'epuck_static.yaml')
    size = vision.marker_size_px
    frame, _ = render(POSES, [orb_template(i, size) for i in range(4)], vision.calibration,
                      look=Look(noise=4), rng=np.random.default_rng(1))
    assert sc.run.mode == 'free'
    assert spin_until(executor, lambda: vision.count_publishers(IMAGE_TOPIC) == 2)
    vision.check_image_publishers()
    assert vision.image_conflict and vision.image_publishers == 2
    frames = vision.frames
    assert spin_until(executor, lambda: (image_pub.publish(array_to_image(frame, 1)) or True)
                      and vision.frames > frames + 3)
    assert got == []  # frames processed, no pose sent
    stray.destroy_publisher(stray_pub)
    assert spin_until(executor, lambda: vision.count_publishers(IMAGE_TOPIC) == 1)
    vision.check_image_publishers()
    assert not vision.image_conflict
    assert spin_until(executor, lambda: (image_pub.publish(array_to_image(frame, 2)) or True) and len(got) >= 4)

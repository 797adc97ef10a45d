#!/usr/bin/env python3
"""Camera frames between two processes over DDS: what arrives, and how late, by size and reliability.

Why the camera loop subscribes to frames reliable and newest-only, and why the rendered camera's
view margin keeps frames under 512 kB: one publisher process sends 250 mono8 frames at 50 Hz, one
subscriber process counts what arrives and the stamp-to-callback latency. Both run with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a domain of their own.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

FRAMES = 250
SIZES = ((640, 480), (760, 600), (840, 680))  # 307 kB, 456 kB, 571 kB


def publisher(width: int, height: int, reliable: bool) -> None:
    import numpy as np
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    rclpy.init()
    node = rclpy.create_node('bench_frames_out')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                     reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)
    pub = node.create_publisher(Image, '/bench/frames', qos)
    data = np.zeros((height, width), np.uint8).tobytes()
    deadline = time.monotonic() + 10.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    for _ in range(FRAMES):
        msg = Image(height=height, width=width, encoding='mono8', step=width)
        msg.data = data
        now = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 10**9)
        pub.publish(msg)
        time.sleep(0.02)
    time.sleep(1.0)
    node.destroy_node()
    rclpy.shutdown()


def subscriber(reliable: bool, seconds: float) -> None:
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    rclpy.init()
    node = rclpy.create_node('bench_frames_in')
    latencies: list[float] = []
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)
    node.create_subscription(Image, '/bench/frames', lambda m: latencies.append(
        (time.time_ns() - m.header.stamp.sec * 10**9 - m.header.stamp.nanosec) / 1e6), qos)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(latencies))
    node.destroy_node()
    rclpy.shutdown()


def measure(width: int, height: int, reliable: bool, domain: int) -> tuple[float, float, float]:
    import numpy as np

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain))
    me = [sys.executable, __file__]
    sub = subprocess.Popen([*me, 'sub', str(int(reliable)), '12'], env=env, stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen([*me, 'pub', str(width), str(height), str(int(reliable))], env=env)
    try:
        pub.wait(timeout=60)
        out, _ = sub.communicate(timeout=60)
    finally:
        for proc in (pub, sub):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    latencies = np.array(json.loads(out.strip().splitlines()[-1]))
    if not len(latencies):
        return 0.0, float('nan'), float('nan')
    return len(latencies) / FRAMES, float(np.percentile(latencies, 50)), float(np.percentile(latencies, 95))


def main() -> None:
    print(f'{FRAMES} mono8 frames at 50 Hz, publisher depth 5, subscriber newest-only (depth 1)')
    print('frame      kB  reliability   arrived   latency p50 / p95 [ms]')
    domain = 1 + os.getpid() % 100
    for width, height in SIZES:
        for reliable in (False, True):
            arrived, p50, p95 = measure(width, height, reliable, domain)
            print(f'{width}x{height} {width * height / 1000:4.0f}  {"reliable   " if reliable else "best effort"}  '
                  f'{arrived:7.1%}   {p50:6.2f} / {p95:6.2f}')


if __name__ == '__main__':
    if len(sys.argv) > 1 and sys.argv[1] == 'pub':
        publisher(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == '1')
    elif len(sys.argv) > 1 and sys.argv[1] == 'sub':
        subscriber(sys.argv[2] == '1', float(sys.argv[3]))
    else:
        main()

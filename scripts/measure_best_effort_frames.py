#!/usr/bin/env python3
"""How many frames of a best-effort camera a best-effort subscriber receives, with and without a Fast DDS profile.

Usage: scripts/measure_best_effort_frames.py [--frames 300] [--fps 15] [--size 640x480]
                                             [--profile config/fastdds_large_frames.xml] [--runs 1]
                                             [--profile-in both|publisher|subscriber]

A publisher process sends `--frames` bgr8 `sensor_msgs/Image` frames of `--size` at `--fps` with the
sensor-data QoS (best effort, keep last 5), as a best-effort camera driver does; a subscriber process
with a best-effort subscription (what the place node's `qos_overrides` make of its image subscription)
counts what arrives. Each run is done once without a profile and once with `--profile` set through
`FASTRTPS_DEFAULT_PROFILES_FILE` (Fast DDS 2, ROS 2 Jazzy) and `FASTDDS_DEFAULT_PROFILES_FILE` (Fast
DDS 3) in both processes (or only the one `--profile-in` names); the two stay on loopback on a random
domain. Prints one JSON line per run and profile. The figures are in docs/ros2.md ("Image QoS").
"""
from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

DEFAULT_PROFILE = Path(__file__).resolve().parents[1] / 'config' / 'fastdds_large_frames.xml'
TOPIC, DONE = 'measure/image', 'measure/done'


def publish(frames: int, fps: float, width: int, height: int) -> None:
    """The camera: best-effort frames, then a reliable `done` naming how many were sent."""
    import numpy as np
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node('measure_camera')
    pub = node.create_publisher(Image, TOPIC, qos_profile_sensor_data)
    done = node.create_publisher(String, DONE, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    deadline = time.monotonic() + 30
    while (pub.get_subscription_count() == 0 or done.get_subscription_count() == 0) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)                                  # let discovery settle on both sides
    data = np.random.default_rng(0).integers(0, 256, (height, width, 3), np.uint8).tobytes()
    start = time.monotonic()
    for i in range(frames):
        msg = Image(height=height, width=width, encoding='bgr8', step=width * 3, data=data)
        msg.header.stamp.sec, msg.header.frame_id = i, 'camera'
        pub.publish(msg)
        time.sleep(max(0.0, start + (i + 1) / fps - time.monotonic()))
    time.sleep(1.0)
    done.publish(String(data=str(frames)))
    time.sleep(1.0)
    node.destroy_node()
    rclpy.try_shutdown()


def subscribe() -> None:
    """The best-effort subscriber: counts frames until `done`, prints {"received": n, "sent": m}."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node('measure_subscriber')
    got, sent = [], []
    node.create_subscription(Image, TOPIC, lambda m: got.append(m.header.stamp.sec), qos_profile_sensor_data)
    node.create_subscription(String, DONE, lambda m: sent.append(int(m.data)),
                             QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    deadline = time.monotonic() + 300
    while not sent and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps({'received': len(set(got)), 'sent': sent[0] if sent else None}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def environment(domain: int, profile: Path | None) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    for var in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        env.pop(var, None)
        if profile is not None:
            env[var] = str(profile)
    return env


def measure(args, profile: Path | None) -> dict:
    domain = random.randint(100, 200)
    me = [sys.executable, __file__, '--frames', str(args.frames), '--fps', str(args.fps), '--size', args.size]
    sub_env = environment(domain, profile if args.profile_in in ('both', 'subscriber') else None)
    pub_env = environment(domain, profile if args.profile_in in ('both', 'publisher') else None)
    sub = subprocess.Popen(me + ['--role', 'subscriber'], env=sub_env, stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen(me + ['--role', 'publisher'], env=pub_env)
    pub.wait(args.frames / args.fps + 120)
    out, _ = sub.communicate(timeout=120)
    result = json.loads(out.strip().splitlines()[-1])
    return {'size': args.size, 'fps': args.fps, 'profile': str(profile) if profile else None,
            'profile_in': args.profile_in if profile else None, **result}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--frames', type=int, default=300)
    parser.add_argument('--fps', type=float, default=15.0)
    parser.add_argument('--size', default='640x480')
    parser.add_argument('--profile', type=Path, default=DEFAULT_PROFILE)
    parser.add_argument('--runs', type=int, default=1)
    parser.add_argument('--profile-in', choices=('both', 'publisher', 'subscriber'), default='both')
    parser.add_argument('--role', choices=('publisher', 'subscriber'), help=argparse.SUPPRESS)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.lower().split('x'))
    if args.role == 'publisher':
        publish(args.frames, args.fps, width, height)
    elif args.role == 'subscriber':
        subscribe()
    else:
        for _ in range(args.runs):
            for profile in (None, args.profile.resolve()):
                print(json.dumps(measure(args, profile)), flush=True)


if __name__ == '__main__':
    main()

#!/usr/bin/env python3
"""A minimal sarmap robot publisher in Python, for integrators.

It publishes, exactly as a real agent would (docs/protocol.md):
  sarmap/@v1/<mission>/<robot>/camera/<camera>       CameraInfo (once, then on change)
  sarmap/@v1/<mission>/<robot>/pose                  RobotPose
  sarmap/@v1/<mission>/<robot>/detections/<camera>   DetectionFrame (one per processed image)

Payloads are JSON marked with Zenoh's application/json encoding. The "detections" here are a
person standing 4 m in front of a static ground robot whose camera looks north, so a sarmap
server should place a victim near (0, 4) in the mission frame.

    pip install eclipse-zenoh==1.10.2
    python3 examples/python/robot_publisher.py --connect tcp/127.0.0.1:7447 --frames 60
"""

import argparse
import json
import math
import time

import zenoh

WIDTH, HEIGHT, FX = 640, 480, 320.0  # 90 degree horizontal field of view
CAMERA_HEIGHT = 0.5  # metres above the ground


def now_ns() -> int:
    return time.time_ns()


def camera_info(robot: str, camera: str) -> dict:
    # Camera optical frame (x right, y down, z forward) -> body FLU (x forward, y left, z up):
    # optical z = body x, optical x = -body y, optical y = -body z.
    # As a quaternion [x, y, z, w] that rotation is (-0.5, 0.5, -0.5, 0.5).
    return {
        "v": 1,
        "robot": robot,
        "camera": camera,
        "stamp_ns": now_ns(),
        "width": WIDTH,
        "height": HEIGHT,
        "intrinsics": {"fx": FX, "fy": FX, "cx": WIDTH / 2, "cy": HEIGHT / 2, "skew": 0.0},
        "distortion": {"k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0},
        "camera_to_body": {"translation": [0.0, 0.0, CAMERA_HEIGHT], "rotation": [-0.5, 0.5, -0.5, 0.5]},
        "ground_z_m": 0.0,
    }


def robot_pose(robot: str) -> dict:
    # Body x (forward) pointing north: a +90 degree yaw about z from ENU x (east).
    half = math.pi / 4
    return {
        "v": 1,
        "robot": robot,
        "stamp_ns": now_ns(),
        "position_enu": [0.0, 0.0, 0.0],
        "orientation": [0.0, 0.0, math.sin(half), math.cos(half)],
        "source": "static",
    }


def person_at(distance: float) -> dict:
    """Box of a 1.70 m person standing `distance` metres ahead on flat ground."""
    feet_v = HEIGHT / 2 + FX * CAMERA_HEIGHT / distance
    head_v = HEIGHT / 2 - FX * (1.70 - CAMERA_HEIGHT) / distance
    half_w = FX * 0.25 / distance
    return {
        "class": "person",
        "class_id": 0,
        "score": 0.9,
        "bbox": {"x_min": WIDTH / 2 - half_w, "y_min": head_v, "x_max": WIDTH / 2 + half_w, "y_max": feet_v},
    }


def detection_frame(robot: str, camera: str, frame: int) -> dict:
    return {
        "v": 1,
        "robot": robot,
        "camera": camera,
        "stamp_ns": now_ns(),
        "frame": frame,
        "image_width": WIDTH,
        "image_height": HEIGHT,
        "detections": [person_at(4.0)],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447", help="Zenoh endpoint of the base station")
    ap.add_argument("--mission", default="demo")
    ap.add_argument("--robot", default="py-ugv")
    ap.add_argument("--camera", default="front")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--fps", type=float, default=15.0)
    ap.add_argument("--wait-s", type=float, default=10.0,
                    help="wait up to this long for the base station's subscription before publishing")
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    base = f"sarmap/@v1/{args.mission}/{args.robot}"
    with zenoh.open(conf) as session:
        put = lambda key, msg: session.put(key, json.dumps(msg), encoding=zenoh.Encoding.APPLICATION_JSON)
        camera_key = f"{base}/camera/{args.camera}"
        # The camera model goes out once: wait until the base station's subscription has reached
        # this session (it crosses the link after the link is up), else it is published to nobody.
        probe = session.declare_publisher(camera_key)
        deadline = time.monotonic() + args.wait_s
        while not probe.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        if not probe.matching_status.matching:
            print(f"no base station subscribed after {args.wait_s} s; publishing anyway")
        probe.undeclare()
        put(camera_key, camera_info(args.robot, args.camera))
        for i in range(args.frames):
            put(f"{base}/pose", robot_pose(args.robot))
            put(f"{base}/detections/{args.camera}", detection_frame(args.robot, args.camera, i))
            time.sleep(1.0 / args.fps)
        time.sleep(0.2)


if __name__ == "__main__":
    main()

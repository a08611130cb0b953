#!/usr/bin/env python3
"""A ROS 2 robot on rmw_zenoh, without ROS: rosbags serialises the messages (CDR, Jazzy
definitions, type hashes by its REP 2011 implementation) and eclipse-zenoh puts them on
rmw_zenoh's keys, `<domain>/<topic>/<pkg>::msg::dds_::<Name>_/<RIHS01 hash>`, with rmw_zenoh's
attachment. It also subscribes to what sarmap publishes back and decodes it with rosbags.

  ros_robot.py hashes
      {"MarkerArray": "RIHS01_…", "NavSatFix": "RIHS01_…"}
  ros_robot.py vectors
      CDR test vectors as hex, for the Rust decoder's tests
  ros_robot.py bag OUT_DIR
      writes the same robot as a ROS 2 bag (MCAP storage) for `sarmap eval`/`replay`
  ros_robot.py run --connect tcp/127.0.0.1:P --seconds S
      publishes a ground robot (CameraInfo, Detection2DArray with a person 5 m ahead, Odometry,
      one truncated Detection2DArray) at 10 Hz, prints what came back as one JSON document.

Used by crates/cli/tests/ros2_bridge.rs and crates/ros2/tests/rosbags.rs.
"""

import argparse
import json
import struct
import sys
import time

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

VISION_MSGS = {
    # vision_msgs 4.1 (ROS 2 Jazzy), the fields of each definition.
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n",
    "vision_msgs/msg/Detection2D": "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\nvision_msgs/BoundingBox2D bbox\nstring id\n",
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
    # hri_msgs (ROS4HRI, REP 155): one body's OpenPose COCO-18 keypoints, normalised (constants left out).
    "hri_msgs/msg/NormalizedPointOfInterest2D": "float32 x\nfloat32 y\nfloat32 c\n",
    "hri_msgs/msg/Skeleton2D": "std_msgs/Header header\nhri_msgs/NormalizedPointOfInterest2D[18] skeleton\n",
}


def store():
    ts = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in VISION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def dds(name):
    pkg, _, n = name.split("/")
    return f"{pkg}::msg::dds_::{n}_"


def key(ts, domain, topic, name):
    return f"{domain}/{topic.strip('/')}/{dds(name)}/{ts.hash_rihs01(name)}"


def header(ts, t_ns, frame):
    T = ts.types
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9),
        frame_id=frame,
    )


def pose_cov(ts, xyz, q, var):
    T = ts.types
    cov = np.zeros(36)
    for i in range(6):
        cov[i * 7] = var
    return T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=xyz[0], y=xyz[1], z=xyz[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
        covariance=cov,
    )


def camera_info(ts, t_ns):
    T = ts.types
    return T["sensor_msgs/msg/CameraInfo"](
        header=header(ts, t_ns, "front_optical"),
        height=480,
        width=640,
        distortion_model="plumb_bob",
        d=np.array([0.01, -0.002, 0.0005, 0.0, 0.0]),
        k=np.array([500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]),
        r=np.eye(3).flatten(),
        p=np.array([500.0, 0, 320, 0, 0, 500.0, 240, 0, 0, 0, 1, 0]),
        binning_x=0,
        binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def detections(ts, t_ns, boxes):
    """boxes: (class_id, score, cx, cy, w, h, theta)"""
    T = ts.types
    dets = []
    for cls, score, cx, cy, w, h, theta in boxes:
        dets.append(
            T["vision_msgs/msg/Detection2D"](
                header=header(ts, t_ns, "front_optical"),
                results=[
                    T["vision_msgs/msg/ObjectHypothesisWithPose"](
                        hypothesis=T["vision_msgs/msg/ObjectHypothesis"](class_id=cls, score=score),
                        pose=pose_cov(ts, (0, 0, 0), (0, 0, 0, 1), 0.0),
                    )
                ],
                bbox=T["vision_msgs/msg/BoundingBox2D"](
                    center=T["vision_msgs/msg/Pose2D"](
                        position=T["vision_msgs/msg/Point2D"](x=cx, y=cy), theta=theta
                    ),
                    size_x=w,
                    size_y=h,
                ),
                id="",
            )
        )
    return T["vision_msgs/msg/Detection2DArray"](header=header(ts, t_ns, "front_optical"), detections=dets)


def odometry(ts, t_ns, xyz, q):
    T = ts.types
    return T["nav_msgs/msg/Odometry"](
        header=header(ts, t_ns, "map"),
        child_frame_id="base_link",
        pose=pose_cov(ts, xyz, q, 0.0004),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](
                linear=T["geometry_msgs/msg/Vector3"](x=0.1, y=0, z=0),
                angular=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0.01),
            ),
            covariance=np.zeros(36),
        ),
    )


def pose_stamped(ts, t_ns, xyz, q):
    T = ts.types
    p = pose_cov(ts, xyz, q, 0.0).pose
    return T["geometry_msgs/msg/PoseStamped"](header=header(ts, t_ns, "map"), pose=p)


def navsat(ts, t_ns, status):
    T = ts.types
    return T["sensor_msgs/msg/NavSatFix"](
        header=header(ts, t_ns, "gps"),
        status=T["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
        latitude=51.99,
        longitude=4.375,
        altitude=45.5,
        position_covariance=np.array([4.0, 0.1, 0, 0.1, 4.0, 0, 0, 0, 9.0]),
        position_covariance_type=3,
    )


def skeleton(ts, t_ns, points):
    """points: 18 (x_px, y_px, c) in a 640 x 480 image, OpenPose COCO-18 order."""
    T = ts.types
    P = T["hri_msgs/msg/NormalizedPointOfInterest2D"]
    return T["hri_msgs/msg/Skeleton2D"](
        header=header(ts, t_ns, "front_optical"),
        skeleton=[P(x=x / 640.0, y=y / 480.0, c=c) for x, y, c in points],
    )


def standing_person(cx=320.0, top=120.0, bottom=290.0):
    """OpenPose COCO-18 keypoints (px) of a person standing facing the camera: fractions of the
    height from the crown and offsets from the midline; the person's right is the image left."""
    h = bottom - top
    at = lambda dx, fy: (cx + dx, top + fy * h, 0.9)
    return [
        at(0, 0.07),     # nose
        at(0, 0.15),     # neck
        at(-20, 0.18), at(-22, 0.38), at(-22, 0.52),  # right shoulder, elbow, wrist
        at(20, 0.18), at(22, 0.38), at(22, 0.52),     # left shoulder, elbow, wrist
        at(-12, 0.52), at(-12, 0.73), at(-12, 0.95),  # right hip, knee, ankle
        at(12, 0.52), at(12, 0.73), at(12, 0.95),     # left hip, knee, ankle
        at(5, 0.05), at(-5, 0.05),                    # left eye, right eye
        at(9, 0.06), at(-9, 0.06),                    # left ear, right ear
    ]


def cdr(ts, msg, name):
    return bytes(ts.serialize_cdr(msg, name))


def vectors():
    ts = store()
    t = 1_700_000_000_123_456_789
    out = {
        "camera_info": cdr(ts, camera_info(ts, t), "sensor_msgs/msg/CameraInfo").hex(),
        "detections": cdr(
            ts,
            detections(ts, t, [("person", 0.9, 320.0, 205.0, 50.0, 170.0, 0.0), ("2", 0.6, 100.0, 400.0, 40.0, 20.0, 0.3)]),
            "vision_msgs/msg/Detection2DArray",
        ).hex(),
        "odometry": cdr(ts, odometry(ts, t, (1.0, 2.0, 0.1), (0, 0, 0.3826834, 0.9238795)), "nav_msgs/msg/Odometry").hex(),
        "pose_stamped": cdr(ts, pose_stamped(ts, t, (1.0, 2.0, 0.1), (0, 0, 0.3826834, 0.9238795)), "geometry_msgs/msg/PoseStamped").hex(),
        "navsat": cdr(ts, navsat(ts, t, 2), "sensor_msgs/msg/NavSatFix").hex(),
        # Point i at x = 100 + 10 i, y = 120 + 5 i; the left ear (16) unseen.
        "skeleton": cdr(
            ts,
            skeleton(ts, t, [(100.0 + 10 * i, 120.0 + 5 * i, 0.0 if i == 16 else 0.8) for i in range(18)]),
            "hri_msgs/msg/Skeleton2D",
        ).hex(),
        "navsat_big_endian": bytes(
            ts.serialize_cdr(navsat(ts, t, 0), "sensor_msgs/msg/NavSatFix", little_endian=False)
        ).hex(),
    }
    print(json.dumps(out))


def decode_markers(ts, payload):
    m = ts.deserialize_cdr(payload, "visualization_msgs/msg/MarkerArray")
    return [
        {
            "ns": x.ns,
            "id": x.id,
            "type": x.type,
            "action": x.action,
            "frame_id": x.header.frame_id,
            "x": x.pose.position.x,
            "y": x.pose.position.y,
            "scale": [x.scale.x, x.scale.y, x.scale.z],
            "text": x.text,
        }
        for x in m.markers
    ]


def decode_markers_file(path):
    """Decodes a MarkerArray CDR payload written by the Rust encoder's test."""
    ts = store()
    print(json.dumps(decode_markers(ts, open(path, "rb").read())))


def run(a):
    import zenoh

    ts = store()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(conf)
    got = {"marker_arrays": 0, "markers": [], "fixes": [], "attachments": 0}

    def on_markers(sample):
        got["marker_arrays"] += 1
        if sample.attachment is not None and len(bytes(sample.attachment.to_bytes())) == 32:
            got["attachments"] += 1
        got["markers"] = decode_markers(ts, bytes(sample.payload.to_bytes()))

    def on_fix(sample):
        f = ts.deserialize_cdr(bytes(sample.payload.to_bytes()), "sensor_msgs/msg/NavSatFix")
        got["fixes"].append({"frame_id": f.header.frame_id, "lat": f.latitude, "lon": f.longitude})
        got["fixes"] = got["fixes"][-20:]

    subs = [
        s.declare_subscriber(key(ts, 0, "/sarmap/victims", "visualization_msgs/msg/MarkerArray"), on_markers),
        s.declare_subscriber(key(ts, 0, "/sarmap/victim_fixes", "sensor_msgs/msg/NavSatFix"), on_fix),
    ]
    k_cam = key(ts, 0, "/ugv/camera_info", "sensor_msgs/msg/CameraInfo")
    k_det = key(ts, 0, "/ugv/detections", "vision_msgs/msg/Detection2DArray")
    k_odom = key(ts, 0, "/ugv/odom", "nav_msgs/msg/Odometry")
    k_skel = key(ts, 0, "/humans/bodies/b1/skeleton2d", "hri_msgs/msg/Skeleton2D")
    gid = bytes(range(16))
    seq = 0
    t_end = time.time() + a.seconds
    sent = 0
    # Let the bridge's subscriptions reach this session before the first sample.
    time.sleep(1.0)
    while time.time() < t_end:
        t = time.time_ns()
        for k, msg, name in [
            (k_cam, camera_info(ts, t), "sensor_msgs/msg/CameraInfo"),
            (k_odom, odometry(ts, t, (0.0, 0.0, 0.0), (0, 0, 0, 1)), "nav_msgs/msg/Odometry"),
            # The pose estimator's skeleton before the detector's boxes of the same image: the
            # bridge sends each image's boxes at once, with the skeletons that came before.
            (k_skel, skeleton(ts, t, standing_person()), "hri_msgs/msg/Skeleton2D"),
            (k_det, detections(ts, t, [("person", 0.9, 320.0, 205.0, 50.0, 170.0, 0.0)]), "vision_msgs/msg/Detection2DArray"),
        ]:
            seq += 1
            att = struct.pack("<qq", seq, t) + gid
            s.put(k, cdr(ts, msg, name), attachment=att)
        sent += 1
        if sent == 3:
            # A truncated payload: counted and logged by the bridge, nothing else lost.
            s.put(k_det, cdr(ts, detections(ts, t, []), "vision_msgs/msg/Detection2DArray")[:9])
        time.sleep(0.1)
    # What sarmap sends back keeps coming for a moment after the last detection.
    time.sleep(a.linger)
    for x in subs:
        x.undeclare()
    s.close()
    got["frames_sent"] = sent
    print(json.dumps(got))


def bag(a):
    """Writes a ROS 2 bag (MCAP storage) of the same robot: 8 s at 10 Hz of CameraInfo,
    Odometry and a person 5 m ahead, plus a topic the bridge config does not name."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = store()
    t0 = 1_750_000_000_000_000_000
    with Writer(a.out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {
            name: w.add_connection(topic, name, typestore=ts)
            for topic, name in [
                ("/ugv/camera_info", "sensor_msgs/msg/CameraInfo"),
                ("/ugv/odom", "nav_msgs/msg/Odometry"),
                ("/ugv/detections", "vision_msgs/msg/Detection2DArray"),
                ("/ugv/fix", "sensor_msgs/msg/NavSatFix"),
            ]
        }
        for i in range(80):
            t = t0 + i * 100_000_000
            for name, msg in [
                ("sensor_msgs/msg/CameraInfo", camera_info(ts, t)),
                ("nav_msgs/msg/Odometry", odometry(ts, t, (0.0, 0.0, 0.0), (0, 0, 0, 1))),
                ("vision_msgs/msg/Detection2DArray", detections(ts, t, [("person", 0.9, 320.0, 205.0, 50.0, 170.0, 0.0)])),
                ("sensor_msgs/msg/NavSatFix", navsat(ts, t, 0)),
            ]:
                w.write(conns[name], t, cdr(ts, msg, name))
    print(json.dumps({"frames": 80}))


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("hashes")
    sub.add_parser("vectors")
    dm = sub.add_parser("decode-markers")
    dm.add_argument("file")
    b = sub.add_parser("bag")
    b.add_argument("out")
    r = sub.add_parser("run")
    r.add_argument("--connect", required=True)
    r.add_argument("--seconds", type=float, default=6.0)
    r.add_argument("--linger", type=float, default=3.0)
    a = ap.parse_args()
    if a.cmd == "hashes":
        ts = store()
        print(json.dumps({n.split("/")[-1]: ts.hash_rihs01(n) for n in ["visualization_msgs/msg/MarkerArray", "sensor_msgs/msg/NavSatFix"]}))
    elif a.cmd == "vectors":
        vectors()
    elif a.cmd == "bag":
        bag(a)
    elif a.cmd == "decode-markers":
        decode_markers_file(a.file)
    else:
        run(a)


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Interop check of ssil-rs bags against the Python MCAP peers.

Opens every bag listed in an ``expected.json`` written by
``cargo run -p dataset-mcap --example interop_bag -- DIR``, decodes every message with
``mcap_ros2``'s decoder (PyPI ``mcap`` + ``mcap-ros2-support``; the decoder parses our embedded
ros2msg schemas, so a bad schema text fails here), and checks the header profile, the channel
and schema encodings, the chunking, the message counts per topic, that log_time equals the header
stamp, and the field values of every frame against expected.json.

Usage: check_mcap.py DIR/expected.json
Exits 0 when everything matches, 1 on any mismatch (each one printed), 2 on bad usage.
"""

import json
import math
import os
import struct
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


class Checker:
    def __init__(self):
        self.failures = []
        self.checks = 0

    def eq(self, what, found, expected):
        self.checks += 1
        if found != expected:
            self.failures.append(f"{what}: found {found!r}, expected {expected!r}")

    def close(self, what, found, expected, tol=1e-12):
        self.checks += 1
        found, expected = list(found), list(expected)
        if len(found) != len(expected) or any(
            not math.isclose(a, b, rel_tol=0.0, abs_tol=tol) for a, b in zip(found, expected)
        ):
            self.failures.append(f"{what}: found {found!r}, expected {expected!r}")


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def unpack_points(msg):
    """(x, y, z, intensity, ring, t) per point, from the declared fields and little-endian data."""
    formats = {2: "B", 4: "H", 7: "f", 8: "d"}
    fields = {f.name: f for f in msg.fields}
    order = ["x", "y", "z", "intensity", "ring", "t"]
    out = []
    data = bytes(msg.data)
    endian = ">" if msg.is_bigendian else "<"
    for row in range(msg.height):
        for col in range(msg.width):
            base = row * msg.row_step + col * msg.point_step
            point = []
            for name in order:
                f = fields[name]
                (v,) = struct.unpack_from(endian + formats[f.datatype], data, base + f.offset)
                point.append(v)
            out.append(point)
    return out


def png_size(data):
    data = bytes(data)
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        return None
    return struct.unpack(">II", data[16:24])


def check_bag(c, path, bag, expected):
    name = bag["file"]
    failures_before = len(c.failures)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        c.eq(f"{name}: profile", reader.get_header().profile, expected["profile"])
        summary = reader.get_summary()
        compressions = sorted({ci.compression for ci in summary.chunk_indexes})
        if bag["compression"] == "none":
            c.eq(f"{name}: chunks", len(summary.chunk_indexes), 0)
        else:
            c.eq(f"{name}: chunk compression", compressions, [bag["compression"]])

        topics = dict(expected["topics"])
        topics[bag["camera"]["topic"]] = {"type": bag["camera"]["type"], "count": expected["camera_count"]}
        by_topic = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            c.eq(f"{name}: {channel.topic} message encoding", channel.message_encoding, "cdr")
            c.eq(f"{name}: {channel.topic} schema encoding", schema.encoding, "ros2msg")
            if channel.topic in topics:
                c.eq(f"{name}: {channel.topic} type", schema.name, topics[channel.topic]["type"])
            header = getattr(decoded, "header", None)
            if header is None and channel.topic == "/tf_static":
                header = decoded.transforms[0].header
            if header is not None:
                c.eq(f"{name}: {channel.topic} log_time = header stamp", message.log_time, stamp_ns(header))
            by_topic.setdefault(channel.topic, []).append(decoded)

    c.eq(f"{name}: topics", sorted(by_topic), sorted(topics))
    for topic, t in topics.items():
        c.eq(f"{name}: {topic} count", len(by_topic.get(topic, [])), t["count"])
    if len(c.failures) > failures_before:
        return  # counts or types are off: the per-frame checks would only repeat it

    ids = expected["frame_ids"]
    tf = by_topic["/tf_static"][0].transforms
    c.eq(f"{name}: tf_static transforms", len(tf), 1)
    want = expected["tf_static"]
    c.eq(f"{name}: tf_static frames", (tf[0].header.frame_id, tf[0].child_frame_id), (want["parent"], want["child"]))
    tr, rot = tf[0].transform.translation, tf[0].transform.rotation
    c.close(f"{name}: tf_static translation", (tr.x, tr.y, tr.z), want["translation"])
    c.close(f"{name}: tf_static rotation", (rot.x, rot.y, rot.z, rot.w), want["rotation_xyzw"])

    experts = iter(by_topic["/expert/steering"])
    camera = by_topic[bag["camera"]["topic"]]
    for i, fr in enumerate(expected["frames"]):
        w = f"{name} frame {i}"
        cloud = by_topic["/lidar/points"][i]
        c.eq(f"{w}: cloud stamp", stamp_ns(cloud.header), fr["stamp_ns"])
        c.eq(f"{w}: cloud frame_id", cloud.header.frame_id, ids["lidar"])
        c.eq(f"{w}: cloud shape", (cloud.height, cloud.width, cloud.point_step, cloud.row_step),
             (1, len(fr["points"]), expected["point_step"], expected["point_step"] * len(fr["points"])))
        c.eq(f"{w}: cloud flags", (cloud.is_bigendian, cloud.is_dense), (False, True))
        c.eq(f"{w}: cloud fields", [[f.name, f.offset, f.datatype, f.count] for f in cloud.fields],
             expected["lidar_fields"])
        c.eq(f"{w}: points", unpack_points(cloud), fr["points"])

        odom = by_topic["/ground_truth/odom"][i]
        c.eq(f"{w}: odom frames", (odom.header.frame_id, odom.child_frame_id), (ids["world"], ids["base_link"]))
        p, q = odom.pose.pose.position, odom.pose.pose.orientation
        c.close(f"{w}: odom position", (p.x, p.y, p.z), fr["base_link_position"])
        c.close(f"{w}: odom orientation", (q.x, q.y, q.z, q.w), fr["base_link_orientation_xyzw"])

        twist = by_topic["/vehicle/twist"][i]
        c.eq(f"{w}: twist frame", twist.header.frame_id, ids["base_link"])
        c.eq(f"{w}: speed", twist.twist.linear.x, fr["speed_mps"])

        steer = by_topic["/vehicle/steering"][i]
        c.eq(f"{w}: measured steering (left +)", steer.steering_wheel_angle_rad, fr["steering_wheel_angle_left_rad"])
        c.eq(f"{w}: measured wheel angle is NaN", math.isnan(steer.wheel_angle_rad), True)

        ins = by_topic["/route/instruction"][i]
        c.eq(f"{w}: instruction", ins.command, fr["command"])

        if fr["expert_left_rad"] is not None:
            e = next(experts)
            c.eq(f"{w}: expert stamp", stamp_ns(e.header), fr["stamp_ns"])
            c.eq(f"{w}: expert (left +)", [e.steering_wheel_angle_rad, e.wheel_angle_rad], fr["expert_left_rad"])

        img = camera[i]
        c.eq(f"{w}: camera stamp", stamp_ns(img.header), fr["camera_stamp_ns"])
        c.eq(f"{w}: camera frame", img.header.frame_id, ids["camera"])
        if bag["camera"]["type"] == "sensor_msgs/msg/Image":
            c.eq(f"{w}: image shape", (img.height, img.width, img.encoding, img.step), (3, 4, "rgb8", 12))
            c.eq(f"{w}: image pixels", list(bytes(img.data)), fr["image_rgb"])
        else:
            c.eq(f"{w}: image format", img.format, "png")
            c.eq(f"{w}: png size", png_size(img.data), (4, 3))


def main(argv):
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[-2])
        return 2
    with open(argv[1]) as f:
        expected = json.load(f)
    base = os.path.dirname(os.path.abspath(argv[1]))
    c = Checker()
    for bag in expected["bags"]:
        before = len(c.failures)
        check_bag(c, os.path.join(base, bag["file"]), bag, expected)
        status = "ok" if len(c.failures) == before else "FAILED"
        print(f"{bag['file']}: {status}")
    for failure in c.failures:
        print(f"  mismatch: {failure}")
    print(f"check_mcap: {c.checks} checks, {len(c.failures)} mismatches, {len(expected['bags'])} bags")
    return 1 if c.failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))

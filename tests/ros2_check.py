#!/usr/bin/env python3
"""Holds the ROS 2 adapter (ros2-bridge) against the `rosbags` package: ROS 2 Jazzy's
message definitions, its CDR and its RIHS01 type hashes, none of them the adapter's.

    ros2_check.py offline DIR
        DIR/types.json lists the adapter's types and hashes; DIR/<Type>.cdr and
        DIR/<Type>.json the adapter's encoding of a message and its values. Checks each
        hash and decodes each payload with rosbags, comparing field by field; writes a
        Twist and a TwistStamped serialised by rosbags to DIR/rosbags_<Type>.cdr.

    ros2_check.py live --listen ENDPOINT --robot NAME --v V --w W --seconds S
        Stands in for a ROS 2 Jazzy machine on rmw_zenoh: a Zenoh peer listening on
        ENDPOINT, which publishes a rosbags-serialised Twist (V m/s, W rad/s) on
        /NAME/cmd_vel at 20 Hz, with rmw_zenoh's key and attachment, and records every
        /NAME/odom it receives (decoded by rosbags) and the adapter's liveliness
        tokens. Prints one JSON object.
"""
import argparse
import json
import math
import pathlib
import struct
import sys
import time

from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)


def dds_name(ros_type):
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def key(domain, topic, ros_type):
    return f"{domain}/{topic.lstrip('/')}/{dds_name(ros_type)}/{TS.hash_rihs01(ros_type)}"


def plain(obj):
    """A rosbags message as plain values (dicts, lists, floats, ints, strings)."""
    if hasattr(obj, "__dataclass_fields__"):
        return {k: plain(getattr(obj, k)) for k in obj.__dataclass_fields__ if k != "__msgtype__"}
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    return obj


def same(a, b, path="$"):
    if isinstance(a, dict):
        if not isinstance(b, dict) or a.keys() != b.keys():
            return f"{path}: fields {sorted(a) if isinstance(a, dict) else a} != {sorted(b) if isinstance(b, dict) else b}"
        for k in a:
            d = same(a[k], b[k], f"{path}.{k}")
            if d:
                return d
        return None
    if isinstance(a, list):
        if not isinstance(b, list) or len(a) != len(b):
            return f"{path}: {a} != {b}"
        for i, (x, y) in enumerate(zip(a, b)):
            d = same(x, y, f"{path}[{i}]")
            if d:
                return d
        return None
    if isinstance(a, float) or isinstance(b, float):
        return None if float(a) == float(b) else f"{path}: {a!r} != {b!r}"
    return None if a == b else f"{path}: {a!r} != {b!r}"


def offline(d):
    d = pathlib.Path(d)
    problems = []
    types = json.loads((d / "types.json").read_text())
    for t in types:
        want = TS.hash_rihs01(t["name"])
        if t["hash"] != want:
            problems.append(f"{t['name']}: hash {t['hash']} != rosbags' {want}")
        if t["dds_name"] != dds_name(t["name"]):
            problems.append(f"{t['name']}: DDS name {t['dds_name']}")
    checked = 0
    for cdr in sorted(d.glob("*.cdr")):
        if cdr.name.startswith("rosbags_"):
            continue
        ros_type = cdr.stem.replace("__", "/")
        value = plain(TS.deserialize_cdr(cdr.read_bytes(), ros_type))
        expected = json.loads(cdr.with_suffix(".json").read_text())
        diff = same(expected, value)
        if diff:
            problems.append(f"{ros_type}: {diff}")
        # And back: rosbags' serialisation of what it read is the adapter's bytes.
        again = bytes(TS.serialize_cdr(TS.deserialize_cdr(cdr.read_bytes(), ros_type), ros_type))
        if again != cdr.read_bytes():
            problems.append(f"{ros_type}: rosbags re-serialises it to other bytes")
        checked += 1
    V, T, TSd = TS.types["geometry_msgs/msg/Vector3"], TS.types["geometry_msgs/msg/Twist"], TS.types[
        "geometry_msgs/msg/TwistStamped"]
    H, Time = TS.types["std_msgs/msg/Header"], TS.types["builtin_interfaces/msg/Time"]
    twist = T(linear=V(x=0.3, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.6))
    (d / "rosbags_geometry_msgs__msg__Twist.cdr").write_bytes(bytes(TS.serialize_cdr(twist, T.__msgtype__)))
    stamped = TSd(header=H(stamp=Time(sec=12, nanosec=34), frame_id="base_link"), twist=twist)
    (d / "rosbags_geometry_msgs__msg__TwistStamped.cdr").write_bytes(bytes(TS.serialize_cdr(stamped, TSd.__msgtype__)))
    print(json.dumps({"types": len(types), "messages_checked": checked, "problems": problems}))
    return 1 if problems or checked == 0 else 0


def live(a):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([a.listen]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    odoms, attachments, problems = [], [], []
    with zenoh.open(conf) as s:
        def on_odom(sample):
            att = sample.attachment
            raw = att.to_bytes() if att is not None else b""
            if len(raw) != 33 or raw[16] != 16:
                problems.append(f"odom attachment of {len(raw)} bytes")
            else:
                seqno, stamp = struct.unpack_from("<qq", raw)
                attachments.append(seqno)
            m = TS.deserialize_cdr(sample.payload.to_bytes(), "nav_msgs/msg/Odometry")
            p, o, tw = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist
            odoms.append({
                "x": p.x, "y": p.y, "yaw": 2 * math.atan2(o.z, o.w),
                "vx": tw.linear.x, "vy": tw.linear.y, "wz": tw.angular.z,
                "frame": m.header.frame_id, "child": m.child_frame_id,
            })

        sub = s.declare_subscriber(key(0, f"/{a.robot}/odom", "nav_msgs/msg/Odometry"), on_odom)
        cmd = s.declare_publisher(key(0, f"/{a.robot}/cmd_vel", "geometry_msgs/msg/Twist"))
        V, T = TS.types["geometry_msgs/msg/Vector3"], TS.types["geometry_msgs/msg/Twist"]
        payload = bytes(TS.serialize_cdr(T(linear=V(x=a.v, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=a.w)),
                                         "geometry_msgs/msg/Twist"))
        gid = bytes(range(16))
        end = time.monotonic() + a.seconds
        n = 0
        tokens = []
        while time.monotonic() < end:
            n += 1
            att = struct.pack("<qq", n, time.time_ns()) + bytes([16]) + gid
            cmd.put(payload, attachment=att)
            if not tokens:
                tokens = [str(r.ok.key_expr) for r in s.liveliness().get("@ros2_lv/0/**", timeout=1.0) if r.ok]
            time.sleep(0.05)
            if len(odoms) >= a.odoms:
                break
        time.sleep(0.5)
        sub.undeclare()
    print(json.dumps({"odoms": odoms, "twists_sent": n, "tokens": tokens,
                      "attachment_seqs_increasing": attachments == sorted(attachments) and len(set(attachments)) == len(attachments),
                      "problems": problems[:10]}))
    return 1 if problems else 0


def main():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    o = sub.add_parser("offline")
    o.add_argument("dir")
    lv = sub.add_parser("live")
    lv.add_argument("--listen", required=True)
    lv.add_argument("--robot", default="wheelbot")
    lv.add_argument("--v", type=float, required=True)
    lv.add_argument("--w", type=float, required=True)
    lv.add_argument("--seconds", type=float, default=60)
    lv.add_argument("--odoms", type=int, default=3000, help="stop once this many odometry messages came")
    a = p.parse_args()
    return offline(a.dir) if a.cmd == "offline" else live(a)


if __name__ == "__main__":
    sys.exit(main())

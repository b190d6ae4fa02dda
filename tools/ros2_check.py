#!/usr/bin/env python3
"""Checks skyhaul's ROS 2 output with real ROS 2 tooling (the ROS tests, tests/ros2.rs).

    ros2_check.py types NAME=HASH...            hashes against rosidl's descriptions and rosbags
    ros2_check.py capture MODE ENDPOINT SECONDS OUT.json
                                                a Zenoh session (MODE router: listening, as
                                                rmw_zenohd; client: connecting) that keeps every
                                                sample under `<domain>/**` (with its attachment)
                                                and every `@ros2_lv/<domain>/**` token
    ros2_check.py live CAPTURE.json RECORDING.mcap
                                                every captured sample decoded with rclpy (rosbags
                                                for tf2_msgs) and compared with the recording
    ros2_check.py bag BAG RECORDING.mcap        a bag (directory: rosbags' rosbag2 reader; .mcap:
                                                mcap-ros2-support) compared message for message
    ros2_check.py goal ENDPOINT X Y Z [FRAME]   publishes a geometry_msgs/PoseStamped goal
    ros2_check.py rviz FILE                     the topics and fixed frame an rviz2 config uses

Prints one JSON object; exits 1 when something does not match. Needs the packages pinned in
tools/requirements-ros2.txt (ROS 2 Jazzy wheels from PyPI); it sets AMENT_PREFIX_PATH and
LD_LIBRARY_PATH to its own prefix and runs itself again, as ROS's typesupport needs.
"""
import json
import math
import os
import struct
import sys
import time

DOMAIN = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
WHEEL_TYPES = {
    "geometry_msgs/msg/PoseStamped",
    "visualization_msgs/msg/MarkerArray",
    "std_msgs/msg/Float64MultiArray",
    "rosgraph_msgs/msg/Clock",
}
TOPIC_TYPES = {
    "/tf": "tf2_msgs/msg/TFMessage",
    "/skyhaul/payload/pose": "geometry_msgs/msg/PoseStamped",
    "/skyhaul/markers": "visualization_msgs/msg/MarkerArray",
    "/skyhaul/metrics": "std_msgs/msg/Float64MultiArray",
    "/clock": "rosgraph_msgs/msg/Clock",
}


def ros_environment():
    """Re-runs this script with ROS's library and package paths, once."""
    if os.environ.get("SKYHAUL_ROS2_ENV") == "1":
        return
    env = dict(os.environ)
    prefix = sys.prefix
    env["SKYHAUL_ROS2_ENV"] = "1"
    env["AMENT_PREFIX_PATH"] = prefix
    env["LD_LIBRARY_PATH"] = os.pathsep.join(
        p for p in [os.path.join(prefix, "lib"), env.get("LD_LIBRARY_PATH", "")] if p
    )
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    os.execve(sys.executable, [sys.executable] + sys.argv, env)


def out(result, ok):
    print(json.dumps(result, sort_keys=True))
    sys.exit(0 if ok else 1)


def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def cmd_types(pairs):
    store = typestore()
    result, ok = {}, True
    for pair in pairs:
        name, ours = pair.split("=", 1)
        pkg, _, ty = name.split("/")
        rosbags = store.hash_rihs01(name)
        path = os.path.join(sys.prefix, "share", pkg, "msg", ty + ".json")
        rosidl = None
        if os.path.exists(path):
            with open(path) as f:
                hashes = json.load(f)["type_hashes"]
            rosidl = next(h["hash_string"] for h in hashes if h["type_name"] == name)
        same = ours == rosbags and (rosidl is None or ours == rosidl)
        ok &= same
        result[name] = {"ours": ours, "rosbags": rosbags, "rosidl": rosidl, "same": same}
    out(result, ok)


def cmd_capture(mode, endpoint, seconds, path):
    import zenoh

    conf = {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}},
    }
    if mode == "router":
        conf["listen"] = {"endpoints": [endpoint]}
    else:
        conf["connect"] = {"endpoints": [endpoint], "timeout_ms": 5000}
        conf["listen"] = {"endpoints": []}
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    samples, tokens = [], {}

    def on_sample(s):
        a = s.attachment
        samples.append(
            {
                "key": str(s.key_expr),
                "payload": s.payload.to_bytes().hex(),
                "attachment": a.to_bytes().hex() if a is not None else None,
            }
        )

    def on_token(s):
        tokens.setdefault(str(s.key_expr), str(s.kind))

    sub = session.declare_subscriber(f"{DOMAIN}/**", on_sample)
    lv = session.liveliness().declare_subscriber(f"@ros2_lv/{DOMAIN}/**", on_token, history=True)
    ready = path + ".ready"
    with open(ready, "w") as f:
        f.write("ready\n")
    deadline = time.time() + seconds
    stop = path + ".stop"
    while time.time() < deadline and not os.path.exists(stop):
        time.sleep(0.05)
    sub.undeclare()
    lv.undeclare()
    session.close()
    with open(path, "w") as f:
        json.dump({"samples": samples, "tokens": sorted(tokens)}, f)
    out({"samples": len(samples), "tokens": len(tokens)}, True)


def recording_steps(path):
    """log time (ns) → (state, metrics, reward) of a skyhaul recording."""
    from mcap.reader import make_reader

    by_topic = {"/skyhaul/state": {}, "/skyhaul/metrics": {}, "/skyhaul/reward": {}}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(by_topic)):
            by_topic[channel.topic][message.log_time] = json.loads(message.data)
    states = by_topic["/skyhaul/state"]
    return {
        t: (s, by_topic["/skyhaul/metrics"][t], by_topic["/skyhaul/reward"][t])
        for t, s in states.items()
        if t in by_topic["/skyhaul/metrics"] and t in by_topic["/skyhaul/reward"]
    }


def quaternion(attitude):
    """world_from_body of roll, pitch, yaw (ZYX), as skyhaul's rotation_from_attitude."""
    roll, pitch, yaw = attitude
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def f32(values):
    """Recorded numbers (the shortest decimals of f32s) as the f32s they are, widened."""
    return [struct.unpack("<f", struct.pack("<f", v))[0] for v in values]


def near(a, b, tol=1e-6):
    return all(abs(x - y) <= tol for x, y in zip(a, b)) and len(a) == len(b)


def stamp_ns(header_stamp):
    return header_stamp.sec * 1_000_000_000 + header_stamp.nanosec


def compare(topic, msg, steps, problems):
    """Whether `msg` (a decoded message of `topic`) holds the recording's values at its stamp."""

    def bad(why):
        problems.append(f"{topic}: {why}")

    if topic == "/clock":
        t = stamp_ns(msg.clock)
    elif topic == "/tf":
        t = stamp_ns(msg.transforms[0].header.stamp)
    elif topic == "/skyhaul/markers":
        t = stamp_ns(msg.markers[0].header.stamp)
    elif topic == "/skyhaul/metrics":
        t = None
    else:
        t = stamp_ns(msg.header.stamp)
    if topic == "/skyhaul/metrics":
        labels = msg.layout.dim[0].label.split(",")
        values = dict(zip(labels, msg.data))
        match = [
            k
            for k, (s, m, r) in steps.items()
            if s["episode"] == values["episode"] and m["time_s"] == values["time_s"]
        ]
        if len(match) != 1:
            return bad(f"no recorded step at episode {values['episode']} t {values['time_s']}")
        s, m, r = steps[match[0]]
        formation = m["formation_error_m"]
        expected = {
            "goal_error_m": m["goal_error_m"],
            "max_swing_deg": m["max_swing_deg"],
            "pendulum_deg": m.get("pendulum_deg"),
            "carried_speed_m_s": m.get("carried_speed_m_s"),
            "max_formation_error_m": max(f32(formation)) if formation else 0.0,
            "reward": r["reward"],
            "return": r["return"],
        }
        for k, v in expected.items():
            if v is None:  # not finite in the recording: NaN on ROS
                if not math.isnan(values[k]):
                    bad(f"{k} {values[k]}, recorded as not finite")
            elif values[k] != f32([v])[0]:
                bad(f"{k} {values[k]} != recorded {v}")
        return
    if t not in steps:
        return bad(f"stamp {t} is no recorded step's log time")
    state, metrics, _ = steps[t]
    bodies = [(f"drone{i}", d) for i, d in enumerate(state["drones"])]
    if state.get("payload"):
        bodies.append(("payload", state["payload"]))
    if topic == "/tf":
        got = {tr.child_frame_id: tr for tr in msg.transforms}
        if sorted(got) != sorted(name for name, _ in bodies):
            return bad(f"frames {sorted(got)}")
        for name, body in bodies:
            tr = got[name].transform
            if got[name].header.frame_id != "world":
                bad(f"{name} in frame {got[name].header.frame_id}")
            p = (tr.translation.x, tr.translation.y, tr.translation.z)
            if list(p) != f32(body["position_m"]):
                bad(f"{name} at {p}, recorded {body['position_m']}")
            q = (tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w)
            if not near(q, quaternion(body["attitude_rad"])):
                bad(f"{name} rotation {q}, recorded attitude {body['attitude_rad']}")
    elif topic == "/skyhaul/payload/pose":
        p, o = msg.pose.position, msg.pose.orientation
        if msg.header.frame_id != "world":
            bad(f"payload pose in frame {msg.header.frame_id}")
        if [p.x, p.y, p.z] != f32(state["payload"]["position_m"]):
            bad(f"payload at {(p.x, p.y, p.z)}")
        if not near((o.x, o.y, o.z, o.w), quaternion(state["payload"]["attitude_rad"])):
            bad(f"payload orientation {(o.x, o.y, o.z, o.w)}")
    elif topic == "/skyhaul/markers":
        by_ns = {}
        for mk in msg.markers:
            by_ns.setdefault(mk.ns, []).append(mk)
        if len(by_ns.get("drones", [])) != len(state["drones"]):
            bad(f"{len(by_ns.get('drones', []))} drone markers")
        # visualization_msgs/Marker types: CUBE 1, SPHERE 2, LINE_LIST 5; each in its frame.
        kinds = {"drones": 1, "payload": 1, "cables": 5, "goal": 2}
        for ns, markers in by_ns.items():
            for mk in markers:
                if mk.type != kinds.get(ns) or mk.action != 0 or not mk.frame_locked:
                    bad(f"marker {ns}/{mk.id}: type {mk.type}, action {mk.action}")
                if min(mk.scale.x, mk.color.a) <= 0:
                    bad(f"marker {ns}/{mk.id} would not show (scale {mk.scale.x}, alpha {mk.color.a})")
        for i, mk in enumerate(sorted(by_ns["drones"], key=lambda m: m.id)):
            if mk.header.frame_id != f"drone{i}":
                bad(f"drone marker {i} in frame {mk.header.frame_id}")
        goal = by_ns["goal"][0].pose.position
        if [goal.x, goal.y, goal.z] != f32(metrics["goal_m"]):
            bad(f"goal marker at {(goal.x, goal.y, goal.z)}, recorded {metrics['goal_m']}")
        if state.get("payload") and len(by_ns["cables"][0].points) != 2 * len(state["drones"]):
            bad(f"{len(by_ns['cables'][0].points)} cable points")


def decoder():
    """(topic, CDR bytes) → a message: rclpy's typesupport where a wheel has the type."""
    from rclpy.serialization import deserialize_message
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray
    from visualization_msgs.msg import MarkerArray

    classes = {
        "geometry_msgs/msg/PoseStamped": PoseStamped,
        "visualization_msgs/msg/MarkerArray": MarkerArray,
        "std_msgs/msg/Float64MultiArray": Float64MultiArray,
        "rosgraph_msgs/msg/Clock": Clock,
    }
    store = typestore()

    def decode(topic, data):
        ty = TOPIC_TYPES[topic]
        if ty in classes:
            return deserialize_message(data, classes[ty]), "rclpy"
        return store.deserialize_cdr(data, ty), "rosbags"

    return decode


def topic_of(key):
    """`0/skyhaul/markers/visualization_msgs::msg::dds_::MarkerArray_/RIHS01_…` → the topic."""
    parts = key.split("/")
    return "/" + "/".join(parts[1:-2]), parts[-2], parts[-1]


def cmd_live(capture_path, recording):
    ros_environment()
    with open(capture_path) as f:
        capture = json.load(f)
    steps = recording_steps(recording)
    decode = decoder()
    decoded, by, problems, sequences = {}, {}, [], {}
    for s in capture["samples"]:
        topic, dds, rihs = topic_of(s["key"])
        if topic not in TOPIC_TYPES:
            continue
        data = bytes.fromhex(s["payload"])
        msg, how = decode(topic, data)
        compare(topic, msg, steps, problems)
        decoded[topic] = decoded.get(topic, 0) + 1
        by[topic] = how
        a = bytes.fromhex(s["attachment"] or "")
        if len(a) != 33 or a[16] != 16:
            problems.append(f"{topic}: attachment {a.hex()}")
        else:
            seq = int.from_bytes(a[:8], "little", signed=True)
            last = sequences.get(topic, 0)
            if seq <= last:
                problems.append(f"{topic}: sequence {seq} after {last}")
            sequences[topic] = seq
    out(
        {
            "decoded": decoded,
            "decoded_with": by,
            "tokens": capture["tokens"],
            "recorded_steps": len(steps),
            "problems": problems[:20],
        },
        not problems and decoded,
    )


def cmd_bag(bag, recording):
    ros_environment()
    steps = recording_steps(recording)
    decode = decoder()
    store = typestore()
    problems, counts, times = [], {}, {}
    if os.path.isdir(bag):
        from pathlib import Path
        from rosbags.rosbag2 import Reader

        with Reader(Path(bag)) as reader:
            for connection, t, data in reader.messages():
                topic = connection.topic
                msg = store.deserialize_cdr(data, connection.msgtype)
                compare(topic, msg, steps, problems)
                # The same bytes through rclpy where a wheel has the type.
                decode(topic, data)
                counts[topic] = counts.get(topic, 0) + 1
                times.setdefault(topic, []).append(t)
            meta = {
                c.topic: {"type": c.msgtype, "qos": len(c.ext.offered_qos_profiles), "digest": c.digest}
                for c in reader.connections
            }
        reader_name = "rosbags"
    else:
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with open(bag, "rb") as f:
            r = make_reader(f, decoder_factories=[DecoderFactory()])
            header_profile = r.get_header().profile
            if header_profile != "ros2":
                problems.append(f"profile {header_profile!r}")
            for schema, channel, message, msg in r.iter_decoded_messages():
                compare(channel.topic, msg, steps, problems)
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                times.setdefault(channel.topic, []).append(message.log_time)
            meta = {
                c.topic: {"encoding": c.message_encoding, "metadata": sorted(c.metadata)}
                for c in r.get_summary().channels.values()
            }
        reader_name = "mcap-ros2-support"
    # Message for message: every recorded step once on each topic, at its log time.
    for topic in ("/tf", "/skyhaul/markers", "/skyhaul/metrics", "/clock"):
        if sorted(times.get(topic, [])) != sorted(steps):
            problems.append(f"{topic}: {counts.get(topic, 0)} messages, {len(steps)} recorded steps")
    out(
        {"reader": reader_name, "messages": counts, "recorded_steps": len(steps),
         "channels": meta, "problems": problems[:20]},
        not problems,
    )


def cmd_goal(endpoint, x, y, z, frame="world"):
    ros_environment()
    import zenoh
    from rclpy.serialization import serialize_message
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = float(x), float(y), float(z)
    data = serialize_message(msg)
    key = (
        f"{DOMAIN}/skyhaul/goal/geometry_msgs::msg::dds_::PoseStamped_/"
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    )
    conf = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": 5000},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    time.sleep(0.5)
    session.put(key, data)
    time.sleep(0.5)
    session.close()
    out({"sent": key, "bytes": len(data)}, True)


def cmd_rviz(path):
    from ruamel.yaml import YAML

    with open(path) as f:
        config = YAML(typ="safe").load(f)
    manager = config["Visualization Manager"]
    topics = {}
    for d in manager["Displays"] + manager["Tools"]:
        topic = (d.get("Topic") or {}).get("Value")
        if topic:
            topics[d.get("Name") or d["Class"]] = topic
    out({"fixed_frame": manager["Global Options"]["Fixed Frame"], "topics": topics}, True)


def main():
    args = sys.argv[1:]
    if not args:
        print(__doc__)
        sys.exit(2)
    cmd, rest = args[0], args[1:]
    if cmd == "types":
        cmd_types(rest)
    elif cmd == "capture":
        cmd_capture(rest[0], rest[1], float(rest[2]), rest[3])
    elif cmd == "live":
        cmd_live(rest[0], rest[1])
    elif cmd == "bag":
        cmd_bag(rest[0], rest[1])
    elif cmd == "goal":
        cmd_goal(*rest)
    elif cmd == "rviz":
        cmd_rviz(rest[0])
    else:
        print(__doc__)
        sys.exit(2)


if __name__ == "__main__":
    main()

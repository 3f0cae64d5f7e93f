"""kinectd as ROS 2 nodes on rmw_zenoh see it, with an independent implementation of
rmw_zenoh's conventions: PyPI's `zenoh-ros2-sdk` (its own liveliness discovery, its own type
hash computation, rosbags' CDR decoder) on the `eclipse-zenoh` package.

Usage: python3 ros2_node.py HOST PORT MESSAGES_DIR [--seconds S]
Connects to kinectd's Zenoh endpoint (as an rmw_zenoh session connects to its router),
lists the ROS 2 topics of domain 0 with their types (`ros2 topic list -t`) and kinectd's
publishers' QoS (`ros2 topic info -v`), then subscribes as ROS 2 subscriptions do: to
`/kinect/points` and `/kinect/depth/camera_info` (volatile), and to `/tf_static` (transient
local, so the latched transforms come from the publisher's history), and to `/tf_static`
again as zenoh-ext's advanced subscriber, which rmw_zenoh's transient-local subscriptions
are. The message
definitions the SDK computes type hashes from and decodes with are written into MESSAGES_DIR
from kinectd's `@channels` catalogue (the SDK would otherwise fetch them from GitHub). Prints one JSON
object of what it found.
"""

import argparse
import json
import math
import os
import struct
import time

import zenoh


def write_definitions(host, port, messages_dir, deadline):
    """The catalogue's ros2msg schemas as .msg files, one per type, as a ROS 2 install has
    them; returns each topic type's own definition."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([f"tcp/{host}:{port}"]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    own = {}
    try:
        while not own and time.time() < deadline:
            for reply in session.get("kinect/*/@channels", timeout=2.0):
                if reply.ok is None:
                    continue
                for c in json.loads(reply.ok.payload.to_bytes())["channels"]:
                    if c["schemaEncoding"] == "ros2msg":
                        own[c["schemaName"]] = split_schema(c["schema"], c["schemaName"], messages_dir)
            if not own:
                time.sleep(0.2)
    finally:
        session.close()
    return own


def split_schema(text, type_name, messages_dir):
    blocks = text.split("\n" + "=" * 80 + "\n")
    for block in [f"MSG: {type_name}\n{blocks[0]}"] + blocks[1:]:
        header, body = block.split("\n", 1)
        package, *_, name = header[len("MSG: "):].strip().split("/")
        path = os.path.join(messages_dir, package, "msg", f"{name}.msg")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w") as f:
            f.write(body)
    return blocks[0]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("host")
    parser.add_argument("port", type=int)
    parser.add_argument("messages_dir")
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    deadline = time.time() + args.seconds
    definitions = write_definitions(args.host, args.port, args.messages_dir, deadline)

    import zenoh_ros2_sdk as ros
    from zenoh_ros2_sdk.qos import QosDurability, QosProfile

    # The SDK's one session, to kinectd (before anything opens one to its default router).
    ros.ZenohSession.get_instance(args.host, args.port)
    ros.get_registry(args.messages_dir)
    # Each type with every type it uses, from MESSAGES_DIR, into the SDK's CDR decoder.
    for type_name in definitions:
        ros.load_message_type(type_name)
    at = {"router_ip": args.host, "router_port": args.port}
    out = {"definitions": sorted(definitions)}
    topics = []
    while time.time() < deadline:
        topics = ros.get_topic_names_and_types(domain_id=0, timeout=1.0, **at)
        if any(name == "/kinect/points" for name, _ in topics):
            break
    out["topics"] = {name: types for name, types in topics}
    info = ros.get_topic_info("/tf_static", domain_id=0, verbose=True, timeout=1.0, **at)
    out["tf_static_publishers"] = [
        {"node": p.node_name, "namespace": p.node_namespace, "qos": p.qos, "hash": p.type_hash}
        for p in (info.publishers if info else [])
    ]

    received = {}

    def keep(topic):
        def callback(msg):
            received.setdefault(topic, msg)
        return callback

    subscriptions = []
    for topic, type_name, qos in [
        ("/kinect/points", "sensor_msgs/msg/PointCloud2", None),
        ("/kinect/depth/camera_info", "sensor_msgs/msg/CameraInfo", None),
        ("/tf_static", "tf2_msgs/msg/TFMessage",
         QosProfile(durability=QosDurability.TRANSIENT_LOCAL, history_depth=1)),
    ]:
        subscriptions.append(ros.ROS2Subscriber(
            topic=topic, msg_type=type_name, callback=keep(topic),
            domain_id=0, qos=qos, **at))
    out["hashes"] = {s.topic: s.type_hash for s in subscriptions}
    # rmw_zenoh's own transient-local subscription is zenoh-ext's advanced subscriber
    # (history from late-detected publishers, heartbeat recovery): the same, joining late.
    import zenoh.ext
    session_mgr = ros.ZenohSession.get_instance()
    tf_key = next(s.keyexpr for s in subscriptions if s.topic == "/tf_static")
    advanced = []
    advanced_subscriber = zenoh.ext.declare_advanced_subscriber(
        session_mgr.session, tf_key, lambda sample: advanced.append(sample.payload.to_bytes()),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zenoh.ext.RecoveryConfig(heartbeat=True),
        subscriber_detection=True)
    while (len(received) < 3 or not advanced) and time.time() < deadline:
        time.sleep(0.1)
    advanced_subscriber.undeclare()
    for s in subscriptions:
        s.close()
    if advanced:
        m = session_mgr.store.deserialize_cdr(advanced[0], "tf2_msgs/msg/TFMessage")
        out["advanced_tf_static"] = [
            {"parent": t.header.frame_id, "child": t.child_frame_id} for t in m.transforms
        ]

    if "/kinect/points" in received:
        m = received["/kinect/points"]
        data = bytes(m.data)
        zs = [struct.unpack_from("<f", data, i * m.point_step + 8)[0]
              for i in range(0, m.width * m.height, 97)]
        out["points"] = {
            "frame_id": m.header.frame_id,
            "width": m.width,
            "height": m.height,
            "fields": [[f.name, f.offset, f.datatype] for f in m.fields],
            "point_step": m.point_step,
            "data_bytes": len(data),
            "z_in_range": all(math.isfinite(z) and 0.3 < z < 10 for z in zs),
        }
    if "/kinect/depth/camera_info" in received:
        m = received["/kinect/depth/camera_info"]
        out["camera_info"] = {"frame_id": m.header.frame_id, "width": m.width, "k": [float(v) for v in m.k]}
    if "/tf_static" in received:
        out["tf_static"] = [
            {"parent": t.header.frame_id, "child": t.child_frame_id}
            for t in received["/tf_static"].transforms
        ]
    print(json.dumps(out))
    os._exit(0)


if __name__ == "__main__":
    main()

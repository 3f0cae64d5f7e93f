"""Decodes a ROS 2 bag with the mcap-ros2-support package (an independent CDR reader) and
prints, as one JSON object, what the test checks: per topic the message count and the
fields of its first message."""
import json
import math
import sys

from mcap_ros2.reader import read_ros2_messages

first = {}
counts = {}
for m in read_ros2_messages(sys.argv[1]):
    topic = m.channel.topic
    counts[topic] = counts.get(topic, 0) + 1
    if topic in first:
        continue
    msg = m.ros_msg
    entry = {"schema": m.schema.name, "log_time": m.log_time_ns,
             "qos": m.channel.metadata.get("offered_qos_profiles")}
    if hasattr(msg, "header"):
        entry["frame_id"] = msg.header.frame_id
        entry["stamp"] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    if m.schema.name == "sensor_msgs/msg/Image":
        entry.update(width=msg.width, height=msg.height, encoding=msg.encoding,
                     step=msg.step, bytes=len(msg.data))
        if msg.encoding == "32FC1":
            import struct
            values = struct.unpack("<%df" % (len(msg.data) // 4), bytes(msg.data))
            valid = [v for v in values if not math.isnan(v)]
            entry["valid"] = len(valid)
            entry["centre"] = values[(msg.height // 2) * msg.width + msg.width // 2]
    elif m.schema.name == "sensor_msgs/msg/CameraInfo":
        entry.update(width=msg.width, height=msg.height, model=msg.distortion_model,
                     d=list(msg.d), k=list(msg.k), p=list(msg.p))
    elif m.schema.name == "sensor_msgs/msg/PointCloud2":
        import struct
        entry.update(width=msg.width, height=msg.height, point_step=msg.point_step,
                     is_dense=msg.is_dense,
                     fields=[[f.name, f.offset, f.datatype, f.count] for f in msg.fields])
        data = bytes(msg.data)
        x, y, z = struct.unpack_from("<3f", data, 0)
        b, g, r, a = data[12:16]
        entry["first"] = [x, y, z, r, g, b, a]
        for k in range(0, len(data), msg.point_step):
            b, g, r, a = data[k + 12:k + 16]
            if a == 255 and r != b:
                x, y, z = struct.unpack_from("<3f", data, k)
                entry["first_coloured"] = [x, y, z, r, g, b, a]
                break
    elif m.schema.name == "tf2_msgs/msg/TFMessage":
        entry["transforms"] = [
            {"parent": t.header.frame_id, "child": t.child_frame_id,
             "translation": [t.transform.translation.x, t.transform.translation.y,
                             t.transform.translation.z],
             "rotation": [t.transform.rotation.x, t.transform.rotation.y,
                          t.transform.rotation.z, t.transform.rotation.w]}
            for t in msg.transforms]
    first[topic] = entry
print(json.dumps({"counts": counts, "first": first}))

"""An independent Zenoh subscriber of kinectd, with the ecosystem's own libraries: the
`eclipse-zenoh` package for the session, Google's `protobuf` to decode each message by the
schema the daemon's catalogue (`PREFIX/ID/@channels`) gives.

Usage: python3 zenoh_subscribe.py ENDPOINT [ENDPOINT ...] --seconds S [--call KEY JSON]...
Connects to the endpoints (no multicast scouting), reads every device's catalogue, asks for
the latched camera_info of every device, subscribes to `kinect/*/points/decimated` for S
seconds, makes the calls asked for, and prints one JSON object: per device its camera
infos (decoded), its cloud messages (count, sequence numbers in order, the first one's
decoded fields) and the calls' replies.
"""

import argparse
import base64
import json
import struct
import threading
import time

import zenoh
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


def message_class(channel):
    """The protobuf class of a catalogue entry, built from its schema."""
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


def attachment(sample):
    """kinectd's attachment: log time and sequence number, little-endian u64s."""
    if sample.attachment is None:
        return None
    raw = sample.attachment.to_bytes()
    if len(raw) != 16:
        return None
    return struct.unpack("<QQ", raw)


def device_of(key):
    return "/".join(str(key).split("/")[:2])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("endpoints", nargs="+")
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--call", nargs=2, action="append", default=[])
    args = parser.parse_args()

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps(args.endpoints))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    out = {"devices": {}, "calls": [], "wildcard_reached_services": False}

    def device(key):
        return out["devices"].setdefault(
            device_of(key), {"camera_info": {}, "clouds": 0, "sequences": [], "cloud": None}
        )

    # The catalogue of every device: which class decodes which key.
    classes = {}
    deadline = time.time() + 20
    while time.time() < deadline:
        for reply in session.get("kinect/*/@channels", timeout=5.0):
            if reply.ok is None:
                continue
            catalogue = json.loads(reply.ok.payload.to_bytes())
            entry = device(catalogue["device"])
            entry["channels"] = len(catalogue["channels"])
            for channel in catalogue["channels"]:
                if channel["schemaEncoding"] == "protobuf":
                    classes[channel["key"]] = message_class(channel)
        if len(out["devices"]) >= len(args.endpoints):
            break
        time.sleep(0.5)

    # Latched: asked for, as a late joiner does.
    for selector in ["kinect/*/depth/camera_info", "kinect/*/rgb/camera_info"]:
        for reply in session.get(selector, timeout=5.0):
            if reply.ok is None:
                continue
            sample = reply.ok
            key = str(sample.key_expr)
            info = classes[key].FromString(sample.payload.to_bytes())
            device(key)["camera_info"][key.split("/", 2)[2]] = {
                "width": info.width,
                "height": info.height,
                "k": list(info.K if hasattr(info, "K") else info.k),
                "frame_id": info.frame_id,
                "encoding": str(sample.encoding),
                "attachment": attachment(sample),
            }

    # A wildcard query is answered by the latched keys only, never by a service.
    for reply in session.get("kinect/**", timeout=5.0):
        if reply.ok is not None and "@srv" in str(reply.ok.key_expr):
            out["wildcard_reached_services"] = True
        if reply.err is not None:
            out["wildcard_reached_services"] = True

    lock = threading.Lock()

    def on_cloud(sample):
        key = str(sample.key_expr)
        with lock:
            entry = device(key)
            entry["clouds"] += 1
            a = attachment(sample)
            entry["sequences"].append(a[1] if a else None)
            if entry["cloud"] is None:
                cloud = classes[key].FromString(sample.payload.to_bytes())
                entry["cloud"] = {
                    "frame_id": cloud.frame_id,
                    "point_stride": cloud.point_stride,
                    "points": len(cloud.data) // max(cloud.point_stride, 1),
                    "fields": [f.name for f in cloud.fields],
                    "encoding": str(sample.encoding),
                }

    subscriber = session.declare_subscriber("kinect/*/points/decimated", on_cloud)
    time.sleep(args.seconds)

    for key, payload in args.call:
        for reply in session.get(key, payload=payload.encode(), timeout=30.0):
            if reply.ok is not None:
                out["calls"].append(
                    {"key": key, "ok": json.loads(reply.ok.payload.to_bytes())}
                )
            else:
                out["calls"].append(
                    {"key": key, "error": reply.err.payload.to_bytes().decode()}
                )
    subscriber.undeclare()
    session.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main()

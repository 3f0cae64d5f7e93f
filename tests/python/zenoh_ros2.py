"""An independent Zenoh subscriber of kinectd in its ROS 2 format (`run --zenoh
--stream-format ros2`): the `eclipse-zenoh` package for the session, and the ROS 2 CDR
decoder of `mcap-ros2-support` (built from the `ros2msg` definitions the daemon's catalogue
gives) for the messages.

Usage: python3 zenoh_ros2.py ENDPOINT --seconds S
Connects to the endpoint (no multicast scouting), reads every device's catalogue, asks for
the latched camera infos and transforms, subscribes to `kinect/*/points` for up to S seconds
(until one cloud arrives), and prints one JSON object per device: what the catalogue says of
those channels, and the decoded messages' fields.
"""

import argparse
import json
import math
import struct
import time

import zenoh
from mcap_ros2._dynamic import generate_dynamic


def decoder(channel):
    """The CDR decoder of a catalogue entry, built from its ros2msg definition."""
    return generate_dynamic(channel["schemaName"], channel["schema"])[channel["schemaName"]]


def cloud_fields(m):
    points = m.width * m.height
    zs = [
        struct.unpack_from("<f", m.data, i * m.point_step + 8)[0] for i in range(points)
    ]
    valid = [z for z in zs if math.isfinite(z)]
    return {
        "frame_id": m.header.frame_id,
        "width": m.width,
        "height": m.height,
        "fields": [[f.name, f.offset, f.datatype, f.count] for f in m.fields],
        "point_step": m.point_step,
        "data_bytes": len(m.data),
        "is_dense": m.is_dense,
        "z_min": min(valid),
        "z_max": max(valid),
    }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("endpoint")
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([args.endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    devices = {}
    deadline = time.time() + args.seconds
    while not devices and time.time() < deadline:
        for reply in session.get("kinect/*/@channels", timeout=2.0):
            if reply.ok is None:
                continue
            catalogue = json.loads(reply.ok.payload.to_bytes())
            devices[catalogue["device"]] = {
                c["key"]: c for c in catalogue["channels"]
            }
        if not devices:
            time.sleep(0.2)
    out = {}
    for device, channels in devices.items():
        d = {"catalogue": {}, "messages": {}}
        for rest in ["points", "depth/camera_info", "rgb/camera_info", "tf"]:
            c = channels[f"{device}/{rest}"]
            d["catalogue"][rest] = {
                k: c[k] for k in ["topic", "encoding", "schemaName", "schemaEncoding", "latched"]
            }
        for rest in ["depth/camera_info", "rgb/camera_info", "tf"]:
            key = f"{device}/{rest}"
            decode = decoder(channels[key])
            # The daemon puts them with its first capture: a catalogue read before it has
            # no answer yet.
            replies = []
            while not replies and time.time() < deadline:
                replies = [r for r in session.get(key, timeout=2.0) if r.ok is not None]
                if not replies:
                    time.sleep(0.2)
            for reply in replies:
                m = decode(reply.ok.payload.to_bytes())
                if rest == "tf":
                    d["messages"][rest] = [
                        {
                            "parent": t.header.frame_id,
                            "child": t.child_frame_id,
                            "translation": [
                                t.transform.translation.x,
                                t.transform.translation.y,
                                t.transform.translation.z,
                            ],
                        }
                        for t in m.transforms
                    ]
                else:
                    d["messages"][rest] = {
                        "frame_id": m.header.frame_id,
                        "width": m.width,
                        "height": m.height,
                        "k": list(m.k),
                        "encoding": str(reply.ok.encoding),
                    }
        decode = decoder(channels[f"{device}/points"])
        clouds = []
        subscriber = session.declare_subscriber(
            f"{device}/points", lambda sample: clouds.append(sample)
        )
        while not clouds and time.time() < deadline:
            time.sleep(0.1)
        subscriber.undeclare()
        if clouds:
            d["messages"]["points"] = cloud_fields(decode(clouds[0].payload.to_bytes()))
            d["messages"]["points"]["encoding"] = str(clouds[0].encoding)
        out[device] = d
    session.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main()

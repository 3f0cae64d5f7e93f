"""Reads a kinectd recording with the official Python `mcap` reader and
`mcap-protobuf-support`, decodes every message, and checks what it finds.

Usage: read_mcap.py FILE.mcap EXPECTED_DEPTH_FRAMES
Prints one line per topic (`topic count`) and exits non-zero on any problem.
"""
import json
import sys

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


class JsonDecoderFactory(McapDecoderFactory):
    """The `json` message encoding (kinectd's status and motor channels)."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding != "json":
            return None
        return lambda data: json.loads(data)


def main() -> int:
    path, expected_depth = sys.argv[1], int(sys.argv[2])
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None, "no summary section"
        assert summary.statistics.message_count > 0
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if schema.encoding == "protobuf":
                name = type(decoded).DESCRIPTOR.full_name
                assert name == schema.name, (name, schema.name)
            if topic in ("/kinect/depth/raw", "/kinect/video/raw"):
                assert decoded.width == 640 and decoded.height == 480, decoded.width
                assert len(decoded.payload) > 0
                assert decoded.host_wall_ns == message.log_time
            elif topic.endswith("/image") or topic == "/groundtruth/depth":
                assert decoded.encoding in ("32FC1", "rgb8", "16UC1"), decoded.encoding
                assert len(decoded.data) == decoded.step * decoded.height
            elif topic.endswith("/camera_info"):
                assert len(decoded.K) == 9 and decoded.K[0] > 100, list(decoded.K)
            elif topic == "/tf":
                assert decoded.parent_frame_id and decoded.child_frame_id
            elif topic == "/kinect/points":
                assert decoded.point_stride == 16
                assert len(decoded.data) % 16 == 0
                assert [f.name for f in decoded.fields][:3] == ["x", "y", "z"]
            elif topic == "/kinect/calibration/applied":
                assert "kinectd-calibration/1" in decoded.toml
            elif topic == "/kinect/motor":
                assert len(decoded["accelerometer_raw"]) == 3
            elif topic == "/kinect/status":
                assert decoded["captures"] >= 1
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "kinectd" in metadata, metadata.keys()
        assert metadata["kinectd"]["kinectd_version"]
    depth = counts.get("/kinect/depth/raw", 0)
    assert depth == expected_depth, f"{depth} depth frames, expected {expected_depth}"
    for topic, n in sorted(counts.items()):
        print(topic, n)
    return 0


if __name__ == "__main__":
    sys.exit(main())

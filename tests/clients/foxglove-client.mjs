// A third-party client of kinectd's live stream: the Foxglove project's own
// @foxglove/ws-protocol client subscribes to a point cloud, an image and a camera
// calibration, and decodes each with protobufjs from the schema the server advertised.
// Usage: node foxglove-client.mjs ws://HOST:PORT
// Prints one JSON line with what it decoded; exit status 0 when all three were decoded and
// are plausible, 1 otherwise (the reason on standard error).
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import { firstMessages } from "./first-messages.mjs";

const wanted = {
  "/kinect/points": "foxglove.PointCloud",
  "/kinect/rgb/image": "foxglove.RawImage",
  "/kinect/depth/camera_info": "foxglove.CameraCalibration",
};

function check(topic, m) {
  if (topic === "/kinect/points") {
    const fields = m.fields.map((f) => f.name).join(",");
    if (m.point_stride !== 16 || fields !== "x,y,z,red,green,blue,alpha") {
      return `cloud stride ${m.point_stride}, fields ${fields}`;
    }
    const view = new DataView(m.data.buffer, m.data.byteOffset, m.data.byteLength);
    const points = m.data.byteLength / 16;
    let inRange = 0;
    for (let i = 0; i < points; i++) {
      const z = view.getFloat32(i * 16 + 8, true);
      if (z > 0.3 && z < 10) inRange++;
    }
    if (points < 1000 || inRange !== points) return `${points} points, ${inRange} within 0.3-10 m`;
    return { points, frame_id: m.frame_id };
  }
  if (topic === "/kinect/rgb/image") {
    if (m.encoding !== "rgb8" || m.data.byteLength !== m.width * m.height * 3 || m.step !== m.width * 3) {
      return `image ${m.width}x${m.height} ${m.encoding}, ${m.data.byteLength} bytes`;
    }
    return { width: m.width, height: m.height, encoding: m.encoding, frame_id: m.frame_id };
  }
  const [fx, , cx, , fy, cy] = m.K ?? m.k;
  if (!(fx > 100 && fy > 100 && cx > 0 && cy > 0) || m.width !== 640) {
    return `calibration ${m.width}x${m.height}, K ${m.K ?? m.k}`;
  }
  return { width: m.width, height: m.height, fx, fy, cx, cy, frame_id: m.frame_id };
}

firstMessages({
  name: "foxglove-client",
  url: process.argv[2],
  wanted,
  encoding: (channel) => channel.encoding === "protobuf",
  timeoutMs: 30000,
  decoderFor: (channel) => {
    const set = descriptor.FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
    const type = protobuf.Root.fromDescriptor(set).lookupType(channel.schemaName);
    // Field names as the schema spells them (point_stride, frame_id).
    return (bytes) => type.toObject(type.decode(bytes), { defaults: true });
  },
  summarise: check,
});

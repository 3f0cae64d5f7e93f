// A third-party client of kinectd's live stream in its ROS 2 format (`run --stream-format
// ros2`): the Foxglove project's @foxglove/ws-protocol client subscribes, and Foxglove's ROS 2
// libraries decode each message by the schema the server advertised (@foxglove/rosmsg
// parses the ros2msg definition, @foxglove/rosmsg2-serialization reads the CDR).
// Usage: node ros2-client.mjs ws://HOST:PORT
// Prints one JSON object, by topic, of what the first message of each topic held; exit
// status 0 when every topic was decoded, 1 otherwise (the reason on standard error).
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import { firstMessages } from "./first-messages.mjs";

const wanted = {
  "/kinect/points": "sensor_msgs/msg/PointCloud2",
  "/kinect/points/organized": "sensor_msgs/msg/PointCloud2",
  "/kinect/depth/image": "sensor_msgs/msg/Image",
  "/kinect/depth/image_mm": "sensor_msgs/msg/Image",
  "/kinect/rgb/image": "sensor_msgs/msg/Image",
  "/kinect/rgb/compressed": "sensor_msgs/msg/CompressedImage",
  "/kinect/depth/camera_info": "sensor_msgs/msg/CameraInfo",
  "/kinect/rgb/camera_info": "sensor_msgs/msg/CameraInfo",
  "/tf_static": "tf2_msgs/msg/TFMessage",
};

const FLOAT32 = 7;

// What a cloud holds: its layout, and over its valid points the depth range and the mean
// colour, unpacked from `rgba` as RViz reads it (0xAARRGGBB in a little-endian uint32).
function cloud(m) {
  const view = new DataView(m.data.buffer, m.data.byteOffset, m.data.byteLength);
  const rgba = m.fields.find((f) => f.name === "rgba");
  let valid = 0;
  let zMin = Infinity;
  let zMax = -Infinity;
  const sum = [0, 0, 0];
  for (let i = 0; i < m.width * m.height; i++) {
    const at = i * m.point_step;
    const z = view.getFloat32(at + 8, true);
    if (!Number.isFinite(z)) continue;
    valid++;
    zMin = Math.min(zMin, z);
    zMax = Math.max(zMax, z);
    const packed = view.getUint32(at + rgba.offset, true);
    sum[0] += (packed >>> 16) & 0xff;
    sum[1] += (packed >>> 8) & 0xff;
    sum[2] += packed & 0xff;
  }
  return {
    frame_id: m.header.frame_id,
    width: m.width,
    height: m.height,
    fields: m.fields.map((f) => [f.name, f.offset, f.datatype, f.count]),
    float32: FLOAT32,
    point_step: m.point_step,
    row_step: m.row_step,
    data_bytes: m.data.byteLength,
    is_dense: m.is_dense,
    is_bigendian: m.is_bigendian,
    valid,
    z_min: zMin,
    z_max: zMax,
    mean_rgb: sum.map((s) => s / Math.max(valid, 1)),
  };
}

// The median of an image's depth pixels (32FC1 metres or 16UC1 millimetres), none counted.
function medianDepth(m) {
  const view = new DataView(m.data.buffer, m.data.byteOffset, m.data.byteLength);
  const values = [];
  for (let y = 0; y < m.height; y++) {
    for (let x = 0; x < m.width; x++) {
      const at = y * m.step;
      const v = m.encoding === "32FC1" ? view.getFloat32(at + x * 4, true) : view.getUint16(at + x * 2, true);
      if (Number.isFinite(v) && v > 0) values.push(v);
    }
  }
  values.sort((a, b) => a - b);
  return { median: values[Math.floor(values.length / 2)], valid: values.length };
}

function summary(topic, m) {
  if (topic.startsWith("/kinect/points")) return cloud(m);
  if (topic === "/tf_static") {
    return m.transforms.map((t) => ({
      parent: t.header.frame_id,
      child: t.child_frame_id,
      translation: [t.transform.translation.x, t.transform.translation.y, t.transform.translation.z],
      rotation: [t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z, t.transform.rotation.w],
    }));
  }
  if (topic.endsWith("camera_info")) {
    return {
      frame_id: m.header.frame_id,
      width: m.width,
      height: m.height,
      distortion_model: m.distortion_model,
      d: Array.from(m.d),
      k: Array.from(m.k),
      p: Array.from(m.p),
    };
  }
  if (topic === "/kinect/rgb/compressed") {
    // A JPEG starts with its SOI marker.
    const soi = m.data[0] === 0xff && m.data[1] === 0xd8;
    return { frame_id: m.header.frame_id, format: m.format, bytes: m.data.byteLength, jpeg_soi: soi };
  }
  const image = {
    frame_id: m.header.frame_id,
    width: m.width,
    height: m.height,
    encoding: m.encoding,
    step: m.step,
    data_bytes: m.data.byteLength,
    stamp_sec: m.header.stamp.sec,
  };
  if (m.encoding === "32FC1" || m.encoding === "16UC1") Object.assign(image, medianDepth(m));
  return image;
}

firstMessages({
  name: "ros2-client",
  url: process.argv[2],
  wanted,
  encoding: (channel) => channel.encoding === "cdr" && channel.schemaEncoding === "ros2msg",
  timeoutMs: 40000,
  decoderFor: (channel) => {
    const reader = new MessageReader(parse(channel.schema, { ros2: true }));
    return (bytes) => reader.readMessage(bytes);
  },
  summarise: summary,
});

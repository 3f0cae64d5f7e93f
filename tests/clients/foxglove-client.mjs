// A third-party client of kinectd's live stream: the Foxglove project's own
// @foxglove/ws-protocol client subscribes to a point cloud, an image and a camera
// calibration, and decodes each with protobufjs from the schema the server advertised.
// Usage: node foxglove-client.mjs ws://HOST:PORT
// Prints one JSON line with what it decoded; exit status 0 when all three were decoded and
// are plausible, 1 otherwise (the reason on standard error).
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";

const { FoxgloveClient } = wsProtocol;
const url = process.argv[2];
const wanted = {
  "/kinect/points": "foxglove.PointCloud",
  "/kinect/rgb/image": "foxglove.RawImage",
  "/kinect/depth/camera_info": "foxglove.CameraCalibration",
};
const decoded = {};
const subscriptions = new Map();

function fail(reason) {
  console.error(`foxglove-client: ${reason}`);
  process.exit(1);
}

const timer = setTimeout(() => fail(`timed out; decoded only ${Object.keys(decoded)}`), 30000);
const client = new FoxgloveClient({
  ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
});
client.on("error", (e) => fail(`connection error: ${e}`));
client.on("advertise", (channels) => {
  for (const channel of channels) {
    const schemaName = wanted[channel.topic];
    if (!schemaName) continue;
    if (channel.schemaName !== schemaName || channel.encoding !== "protobuf") {
      fail(`${channel.topic} advertised as ${channel.schemaName} (${channel.encoding})`);
    }
    const set = descriptor.FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
    const type = protobuf.Root.fromDescriptor(set).lookupType(schemaName);
    subscriptions.set(client.subscribe(channel.id), { topic: channel.topic, type });
  }
  if (subscriptions.size !== 3) fail(`only ${subscriptions.size} of the 3 topics advertised`);
});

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

client.on("message", ({ subscriptionId, data }) => {
  const sub = subscriptions.get(subscriptionId);
  if (!sub || decoded[sub.topic]) return;
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  // Field names as the schema spells them (point_stride, frame_id).
  const message = sub.type.toObject(sub.type.decode(bytes), { defaults: true });
  const result = check(sub.topic, message);
  if (typeof result === "string") fail(`${sub.topic}: ${result}`);
  decoded[sub.topic] = result;
  if (Object.keys(decoded).length === 3) {
    clearTimeout(timer);
    console.log(JSON.stringify(decoded));
    client.close();
    process.exit(0);
  }
});

// The Foxglove project's @foxglove/ws-protocol client calls kinectd's services: a refused
// call (an LED colour the Kinect does not have), then start_recording and stop_recording.
// Usage: node foxglove-services.mjs ws://HOST:PORT
// Prints one JSON line with the answers; exit status 0 when every call was answered as
// expected, 1 otherwise (the reason on standard error).
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;
const url = process.argv[2];
const answers = {};
const services = new Map();
const calls = [
  ["/kinectd/set_led", { mode: "purple" }, "refused"],
  ["/kinectd/start_recording", { name: "node.mcap", products: "images" }, "answered"],
  ["/kinectd/stop_recording", {}, "answered"],
];
let next = 0;

function fail(reason) {
  console.error(`foxglove-services: ${reason}`);
  process.exit(1);
}

const timer = setTimeout(() => fail(`timed out after ${next} call(s)`), 30000);
const client = new FoxgloveClient({
  ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
});

function callNext() {
  if (next === calls.length) {
    clearTimeout(timer);
    console.log(JSON.stringify(answers));
    client.close();
    process.exit(0);
  }
  const [name, request] = calls[next];
  const service = services.get(name);
  if (!service) fail(`${name} is not advertised`);
  client.sendServiceCallRequest({
    serviceId: service.id,
    callId: next + 1,
    encoding: "json",
    data: new TextEncoder().encode(JSON.stringify(request)),
  });
}

client.on("error", (e) => fail(`connection error: ${e}`));
client.on("serverInfo", (info) => {
  if (!info.capabilities.includes("services") || !info.supportedEncodings.includes("json")) {
    fail(`capabilities ${info.capabilities}, encodings ${info.supportedEncodings}`);
  }
});
client.on("advertiseServices", (advertised) => {
  for (const service of advertised) {
    JSON.parse(service.requestSchema);
    JSON.parse(service.responseSchema);
    services.set(service.name, service);
  }
  callNext();
});
client.on("serviceCallFailure", ({ callId, message }) => {
  const [name, , expected] = calls[callId - 1];
  if (expected !== "refused") fail(`${name} refused: ${message}`);
  answers[name] = { refused: message };
  next += 1;
  callNext();
});
client.on("serviceCallResponse", ({ callId, encoding, data }) => {
  const [name, , expected] = calls[callId - 1];
  if (expected !== "answered" || encoding !== "json") fail(`${name} answered in ${encoding}`);
  answers[name] = JSON.parse(new TextDecoder().decode(data));
  next += 1;
  // A recording that holds a few captures.
  setTimeout(callNext, name === "/kinectd/start_recording" ? 500 : 0);
});

// What the test clients share: connect to kinectd's live stream with the Foxglove project's
// @foxglove/ws-protocol client, subscribe to the wanted topics (each advertised with the
// schema and encoding expected), take the first message of each through `summarise`, and
// print them as one JSON object by topic. Exit status 0 when every topic was summarised, 1
// otherwise (the reason on standard error, prefixed by `name`).
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

// wanted: topic -> schema name. decoderFor(channel): a function of a message's bytes.
// summarise(topic, decoded): what to print, or a string saying what is wrong.
export function firstMessages({ name, url, wanted, encoding, timeoutMs, decoderFor, summarise }) {
  const decoded = {};
  const subscriptions = new Map();
  const count = Object.keys(wanted).length;
  const fail = (reason) => {
    console.error(`${name}: ${reason}`);
    process.exit(1);
  };
  const timer = setTimeout(() => fail(`timed out; decoded only ${Object.keys(decoded)}`), timeoutMs);
  const client = new FoxgloveClient({
    ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
  });
  client.on("error", (e) => fail(`connection error: ${e}`));
  client.on("advertise", (channels) => {
    for (const channel of channels) {
      const schemaName = wanted[channel.topic];
      if (!schemaName) continue;
      if (channel.schemaName !== schemaName || !encoding(channel)) {
        fail(`${channel.topic} advertised as ${channel.schemaName} (${channel.encoding}, ${channel.schemaEncoding})`);
      }
      const decode = decoderFor(channel);
      subscriptions.set(client.subscribe(channel.id), { topic: channel.topic, decode });
    }
    if (subscriptions.size !== count) fail(`only ${subscriptions.size} of the ${count} topics advertised`);
  });
  client.on("message", ({ subscriptionId, data }) => {
    const sub = subscriptions.get(subscriptionId);
    if (!sub || decoded[sub.topic]) return;
    const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
    let result;
    try {
      result = summarise(sub.topic, sub.decode(bytes));
    } catch (e) {
      fail(`${sub.topic}: ${e}`);
    }
    if (typeof result === "string") fail(`${sub.topic}: ${result}`);
    decoded[sub.topic] = result;
    if (Object.keys(decoded).length === count) {
      clearTimeout(timer);
      console.log(JSON.stringify(decoded));
      client.close();
      process.exit(0);
    }
  });
}

// Connects to a Foxglove WebSocket server with @foxglove/ws-protocol's client (subprotocol foxglove.sdk.v1, the
// one foxglove-sdk's server speaks), subscribes to every channel and prints one JSON line a message received:
// {"topic", "schema", "encoding", "bytes", "message"} (the message parsed when JSON-encoded; an image's data cut).
// Usage: node client.js ws://HOST:PORT [SECONDS [TOPIC...]]: ends after SECONDS, or once every TOPIC named has
// given 3 messages.
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const url = process.argv[2];
const seconds = Number(process.argv[3] || 20);
const wanted = process.argv.slice(4);
const counts = new Map();
const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const channels = new Map();
const bySub = new Map();
const decoder = new TextDecoder();

client.on("serverInfo", info => console.log(JSON.stringify({ serverInfo: info.name, protocol: ws.protocol })));
client.on("advertise", list => {
  for (const ch of list) {
    channels.set(ch.id, ch);
    bySub.set(client.subscribe(ch.id), ch);
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const ch = bySub.get(subscriptionId);
  const out = { topic: ch.topic, schema: ch.schemaName, encoding: ch.encoding, bytes: data.byteLength };
  if (ch.encoding === "json") {
    const msg = JSON.parse(decoder.decode(data));
    if (typeof msg.data === "string") msg.data = msg.data.slice(0, 64);
    out.message = msg;
  }
  console.log(JSON.stringify(out));
  counts.set(ch.topic, (counts.get(ch.topic) || 0) + 1);
  if (wanted.length && wanted.every(t => (counts.get(t) || 0) >= 3)) { client.close(); process.exit(0); }
});
client.on("error", e => { console.error(String(e && e.message || e)); });
client.on("close", () => process.exit(0));
setTimeout(() => { client.close(); process.exit(0); }, seconds * 1000);

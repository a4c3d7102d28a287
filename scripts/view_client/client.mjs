// The live view's independent peer: a Foxglove WebSocket client on the npm package
// @foxglove/ws-protocol (over `ws`), which decodes what it receives with protobufjs from the
// schema each channel advertises (a FileDescriptorSet, base64), as Foxglove does.
//
//   node client.mjs read ws://HOST:PORT TOPIC[,TOPIC...] [SECONDS]
//     subscribes to the topics, decodes every message, prints one JSON line a message and a last
//     summary line; exits 0 once every topic has given a decodable message (or the server closed
//     after they did), 1 if a message did not decode or a topic gave none within SECONDS.
//   node client.mjs stall ws://HOST:PORT
//     subscribes to every channel, then stops reading its socket (a stalled viewer), and stays
//     so until it is killed; prints "stalled N" once subscribed to N channels.
import wsProtocol from "@foxglove/ws-protocol";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import WebSocket from "ws";

const [mode, url, topicsArg, secondsArg] = process.argv.slice(2);
if (!mode || !url || (mode === "read" && !topicsArg)) {
  console.error("usage: client.mjs read URL TOPICS [SECONDS] | client.mjs stall URL");
  process.exit(2);
}

const { FoxgloveClient } = wsProtocol;
// The foxglove crate's server (0.30) speaks the protocol under its current name, foxglove.sdk.v1,
// the same messages as foxglove.websocket.v1 (this package's SUPPORTED_SUBPROTOCOL), which it
// no longer accepts in the handshake: both are offered, the server picks the one it knows.
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, "foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
client.on("error", (e) => {
  console.error(`client error: ${e?.message ?? e}`);
});

/** A decoder of a channel's messages, from its advertised schema. */
function decoderOf(channel) {
  if (channel.encoding === "protobuf") {
    if (channel.schemaEncoding !== undefined && channel.schemaEncoding !== "protobuf") {
      throw new Error(`${channel.topic}: protobuf with schema encoding ${channel.schemaEncoding}`);
    }
    const fds = descriptor.FileDescriptorSet.decode(Buffer.from(channel.schema, "base64"));
    const type = protobuf.Root.fromDescriptor(fds).lookupType(channel.schemaName);
    return (data) => type.toObject(type.decode(data), { longs: Number, bytes: Buffer });
  }
  if (channel.encoding === "json") {
    return (data) => JSON.parse(Buffer.from(data).toString("utf8"));
  }
  throw new Error(`${channel.topic}: unknown encoding ${channel.encoding}`);
}

/** What a decoded message holds, checked against what its schema promises. */
function describe(schemaName, msg) {
  switch (schemaName) {
    case "foxglove.CompressedImage": {
      const png = Buffer.from(msg.data).subarray(0, 8).equals(Buffer.from([0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a]));
      if (msg.format !== "png" || !png) throw new Error(`image: format ${msg.format}, PNG signature ${png}`);
      return { frame_id: msg.frameId, format: msg.format, bytes: msg.data.length };
    }
    case "foxglove.SceneUpdate": {
      const entities = msg.entities ?? [];
      if (entities.length === 0) throw new Error("scene update without an entity");
      return {
        entities: entities.map((e) => ({
          id: e.id,
          frame_id: e.frameId,
          spheres: (e.spheres ?? []).length,
          colours: (e.spheres ?? []).map((s) => [s.color?.r ?? 0, s.color?.g ?? 0, s.color?.b ?? 0]),
          centre: (e.spheres ?? [])[0]?.pose?.position ?? null,
        })),
      };
    }
    default:
      return {};
  }
}

if (mode === "read") {
  const wanted = new Set(topicsArg.split(","));
  const seconds = Number(secondsArg ?? 120);
  const channels = new Map(); // subscription id -> { topic, schemaName, decode }
  const received = new Map([...wanted].map((t) => [t, 0]));
  let failed = false;
  const finish = (why) => {
    const missing = [...received].filter(([, n]) => n === 0).map(([t]) => t);
    console.log(JSON.stringify({ summary: Object.fromEntries(received), missing, why }));
    process.exit(failed || missing.length > 0 ? 1 : 0);
  };
  client.on("advertise", (advertised) => {
    for (const channel of advertised) {
      console.error(`advertised ${channel.topic} (${channel.encoding}, ${channel.schemaName})`);
      if (!wanted.has(channel.topic)) continue;
      let decode;
      try {
        decode = decoderOf(channel);
      } catch (e) {
        console.error(`${channel.topic}: ${e.message}`);
        failed = true;
        continue;
      }
      const id = client.subscribe(channel.id);
      channels.set(id, { topic: channel.topic, schemaName: channel.schemaName, decode });
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const ch = channels.get(subscriptionId);
    if (!ch) return;
    try {
      const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
      const fields = describe(ch.schemaName, ch.decode(bytes));
      received.set(ch.topic, received.get(ch.topic) + 1);
      console.log(JSON.stringify({ topic: ch.topic, schema: ch.schemaName, log_time: Number(timestamp), ...fields }));
    } catch (e) {
      console.error(`${ch.topic}: a message does not decode: ${e.message}`);
      failed = true;
    }
  });
  client.on("close", () => finish("closed"));
  setTimeout(() => finish("timeout"), seconds * 1000);
} else if (mode === "stall") {
  client.on("advertise", (advertised) => {
    for (const channel of advertised) client.subscribe(channel.id);
    // The subscriptions are written; from now on nothing is read from the socket.
    setImmediate(() => {
      ws._socket.pause();
      console.log(`stalled ${advertised.length}`);
    });
  });
  setInterval(() => {}, 1 << 30);
} else {
  console.error(`unknown mode ${mode}`);
  process.exit(2);
}

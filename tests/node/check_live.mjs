// Watches `rig run --live` with Foxglove's own WebSocket client (@foxglove/ws-protocol, the
// protocol library the Foxglove app's live connection is built on) and checks the shipped
// layout against what it receives.
//
//   node tests/node/check_live.mjs LAYOUT.json ws://HOST:PORT SECONDS
//
// Connects (retrying for up to 30 s while the rig starts), subscribes to every advertised
// channel, decodes each message as its advertised encoding says (JSON, against a JSON
// Schema that must parse), and after SECONDS of messages, or when the server closes,
// checks that every plotted path of the layout gave numbers (the wake-up latency too),
// that the 3D panel's live topics have the schemas it draws, and that /tf carried
// world -> body. Prints a line per channel and per
// plot path; exits 1 with the problems if there are any.

import WebSocket from "ws";
import wsProtocol from "@foxglove/ws-protocol";

const { FoxgloveClient } = wsProtocol;
import { checkLayout, readLayout } from "./layout.mjs";

const [layoutPath, url, secondsArg] = process.argv.slice(2);
const seconds = Number(secondsArg);
if (!layoutPath || !url || !(seconds > 0 && seconds <= 600)) {
  console.error("usage: check_live.mjs LAYOUT.json ws://HOST:PORT SECONDS (0 < SECONDS <= 600)");
  process.exit(2);
}
const layout = readLayout(layoutPath);
// The 3D panel's topics that are live: the path is drawn once, from the recording.
layout.scene.topics = layout.scene.topics.filter((t) => t !== "/reference/path");
const utf8 = new TextDecoder();

const problems = [];
const channels = new Map(); // subscription id -> channel
const seen = new Map(); // topic -> { schemaName, msgs }
let serverName;
let first;

// The client is handed the socket before it opens, as the app does; a refused connection
// (the rig not up yet) is retried with a fresh pair.
function connect(deadline) {
  return new Promise((resolve, reject) => {
    const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
    const client = new FoxgloveClient({ ws });
    let opened = false;
    ws.once("open", () => {
      opened = true;
      resolve({ ws, client });
    });
    ws.once("error", (e) => {
      if (opened) {
        return;
      }
      if (Date.now() > deadline) {
        reject(new Error(`no live server at ${url}: ${e.message}`));
      } else {
        setTimeout(() => connect(deadline).then(resolve, reject), 100);
      }
    });
    listen(client, () => opened);
  });
}

function listen(client, opened) {
  client.on("serverInfo", (info) => {
    serverName = info.name;
  });
  client.on("advertise", (advertised) => {
    for (const ch of advertised) {
      if (ch.encoding !== "json" || ch.schemaEncoding !== "jsonschema") {
        problems.push(`${ch.topic}: ${ch.encoding} with ${ch.schemaEncoding}`);
        continue;
      }
      try {
        JSON.parse(ch.schema);
      } catch (e) {
        problems.push(`${ch.topic}: its JSON Schema does not parse: ${e.message}`);
      }
      channels.set(client.subscribe(ch.id), ch);
      seen.set(ch.topic, { schemaName: ch.schemaName, msgs: [] });
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const ch = channels.get(subscriptionId);
    if (!ch) {
      problems.push(`a message on subscription ${subscriptionId}, which was never made`);
      return;
    }
    try {
      const msg = JSON.parse(utf8.decode(data));
      seen.get(ch.topic).msgs.push(msg);
      first ??= timestamp;
    } catch (e) {
      problems.push(`${ch.topic}: a message that is not JSON: ${e.message}`);
    }
  });
  client.on("error", (e) => {
    if (opened()) {
      problems.push(`client error: ${e.message ?? e}`);
    }
  });
}

const { ws, client } = await connect(Date.now() + 30_000);
if (ws.protocol !== FoxgloveClient.SUPPORTED_SUBPROTOCOL) {
  console.error(`server chose subprotocol ${JSON.stringify(ws.protocol)}`);
  process.exit(1);
}

await new Promise((resolve) => {
  const stop = setTimeout(resolve, seconds * 1000);
  ws.once("close", () => {
    clearTimeout(stop);
    resolve();
  });
});
client.close();

const res = checkLayout(layout, seen);
problems.push(...res.problems);
console.log(`${url} (${serverName}): ${seen.size} channels, first message at ${first} ns`);
for (const [topic, s] of seen) {
  console.log(`  ${topic} (${s.schemaName}): ${s.msgs.length} messages`);
}
for (const l of res.lines) {
  console.log(`  ${l}`);
}
for (const p of problems) {
  console.log(`  PROBLEM ${p}`);
}
process.exit(problems.length > 0 ? 1 : 0);

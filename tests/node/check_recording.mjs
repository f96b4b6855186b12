// Reads quadrig recordings the way the Foxglove app loads a file, with the libraries it
// is built on, and checks the shipped layout against them.
//
//   node tests/node/check_recording.mjs LAYOUT.json RUN_DIR [RUN_DIR...]
//
// For each RUN_DIR/flight.mcap:
// - McapIndexedReader (@mcap/core) with the decompressors of @mcap/support: a file with no
//   chunk index is one Foxglove loads with its unindexed reader, which the file must be
//   (quadrig writes no index);
// - McapStreamReader, as that unindexed loader does: every record, chunk CRCs checked,
//   LZ4 and zstd chunks through the same decompressors;
// - every message decoded as Foxglove does: CDR with the ros2msg schema parsed by
//   @foxglove/rosmsg and read by @foxglove/rosmsg2-serialization; JSON with JSON.parse;
// - the message counts against the summary's statistics;
// - every plotted path of the layout gives numbers, the 3D panel's topics have the schemas
//   it draws, and /tf carries world -> body (the /timing/* plots only where the file has
//   those channels: `rig run`).
// Prints a line per file and per plot path; exits 1 with the problems if there are any.

import { readFileSync } from "node:fs";
import { join } from "node:path";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import { parse as parseRosmsg } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import { checkLayout, readLayout } from "./layout.mjs";

const [layoutPath, ...dirs] = process.argv.slice(2);
if (!layoutPath || dirs.length === 0) {
  console.error("usage: check_recording.mjs LAYOUT.json RUN_DIR [RUN_DIR...]");
  process.exit(2);
}
const layout = readLayout(layoutPath);
const decompressHandlers = await loadDecompressHandlers();
const utf8 = new TextDecoder();
let failed = false;

function decoderFor(channel, schema) {
  if (channel.messageEncoding === "cdr" && schema.encoding === "ros2msg") {
    const reader = new MessageReader(parseRosmsg(utf8.decode(schema.data), { ros2: true }));
    // (That the schema accounts for every byte, which a CDR reader does not check, is
    // tests/python/check_flight.py's.)
    return (data) => reader.readMessage(data);
  }
  if (channel.messageEncoding === "json" && schema.encoding === "jsonschema") {
    JSON.parse(utf8.decode(schema.data));
    return (data) => JSON.parse(utf8.decode(data));
  }
  throw new Error(`${channel.topic}: ${channel.messageEncoding} with ${schema.encoding}`);
}

for (const dir of dirs) {
  const path = join(dir, "flight.mcap");
  const bytes = new Uint8Array(readFileSync(path));
  const problems = [];

  const readable = {
    size: async () => BigInt(bytes.byteLength),
    read: async (offset, length) => bytes.subarray(Number(offset), Number(offset + length)),
  };
  let indexed;
  try {
    const r = await McapIndexedReader.Initialize({ readable, decompressHandlers });
    indexed = `indexed reader: ${r.chunkIndexes.length} chunk indexes, ${r.channelsById.size} channels`;
    if (r.chunkIndexes.length !== 0 && r.channelsById.size !== 0) {
      problems.push("the file has chunk indexes: Foxglove would take its indexed reader");
    }
  } catch (e) {
    indexed = `indexed reader refused it (${e.message})`;
  }

  const reader = new McapStreamReader({
    includeChunks: true,
    decompressHandlers,
    validateCrcs: true,
  });
  reader.append(bytes);
  const schemas = new Map();
  const channels = new Map();
  const decoders = new Map();
  const seen = new Map();
  const compressions = new Set();
  let statistics;
  let messages = 0;
  try {
    for (let rec; (rec = reader.nextRecord()); ) {
      switch (rec.type) {
        case "Schema":
          schemas.set(rec.id, rec);
          break;
        case "Channel":
          channels.set(rec.id, rec);
          break;
        case "Chunk":
          compressions.add(rec.compression);
          break;
        case "Statistics":
          statistics = rec;
          break;
        case "Message": {
          const channel = channels.get(rec.channelId);
          const schema = channel && schemas.get(channel.schemaId);
          if (!schema) {
            throw new Error(`message on channel ${rec.channelId} with no schema`);
          }
          let decode = decoders.get(channel.id);
          if (!decode) {
            decode = decoderFor(channel, schema);
            decoders.set(channel.id, decode);
          }
          const msg = decode(rec.data);
          let s = seen.get(channel.topic);
          if (!s) {
            s = { schemaName: schema.name, msgs: [], count: 0 };
            seen.set(channel.topic, s);
          }
          s.msgs.push(msg);
          s.count += 1;
          messages += 1;
          break;
        }
        default:
          break;
      }
    }
    if (!reader.done()) {
      problems.push(`the stream reader stopped with ${reader.bytesRemaining()} bytes left`);
    }
  } catch (e) {
    problems.push(`reading: ${e.message}`);
  }
  if (!compressions.has("lz4") && !compressions.has("zstd")) {
    problems.push(`chunk compressions ${[...compressions]}`);
  }
  if (statistics === undefined) {
    problems.push("no statistics");
  } else {
    if (BigInt(messages) !== statistics.messageCount) {
      problems.push(`${messages} messages read, the statistics say ${statistics.messageCount}`);
    }
    for (const [id, n] of statistics.channelMessageCounts) {
      const got = seen.get(channels.get(id)?.topic)?.count ?? 0;
      if (BigInt(got) !== n) {
        problems.push(`${channels.get(id)?.topic}: ${got} messages, the statistics say ${n}`);
      }
    }
  }
  const hasTiming = [...seen.keys()].some((t) => t.startsWith("/timing/"));
  const res = checkLayout(layout, seen, (p) => !hasTiming && p.startsWith("/timing/"));
  problems.push(...res.problems);
  console.log(
    `${path}: ${messages} messages on ${seen.size} topics (${[...compressions].join(", ")} ` +
      `chunks) decoded with Foxglove's readers; ${indexed}`,
  );
  for (const l of res.lines) {
    console.log(`  ${l}`);
  }
  if (problems.length > 0) {
    failed = true;
    for (const p of problems) {
      console.log(`  PROBLEM ${p}`);
    }
  }
}
process.exit(failed ? 1 : 0);

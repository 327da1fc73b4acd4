// Decode every message of an MCAP file with @mcap/core and @foxglove/rosmsg2-serialization,
// using only what the file itself carries (schemas, channels). Prints one JSON line per
// message: {topic, schema, logTime, message}. Used by test/test_bag_npm.py.
import { readFileSync } from "node:fs";
import { McapStreamReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";

const path = process.argv[2];
const reader = new McapStreamReader({ validateCrcs: true });
reader.append(new Uint8Array(readFileSync(path)));
const schemas = new Map();
const channels = new Map();
const readers = new Map();
const plain = (v) => {
  if (typeof v === "bigint") return Number(v);
  if (ArrayBuffer.isView(v)) return Array.from(v, plain);
  if (Array.isArray(v)) return v.map(plain);
  if (v !== null && typeof v === "object") {
    return Object.fromEntries(Object.entries(v).map(([k, x]) => [k, plain(x)]));
  }
  if (typeof v === "number" && !Number.isFinite(v)) return String(v);
  return v;
};
let n = 0;
for (let rec; (rec = reader.nextRecord()); ) {
  if (rec.type === "Schema") {
    schemas.set(rec.id, rec);
  } else if (rec.type === "Channel") {
    channels.set(rec.id, rec);
    const schema = schemas.get(rec.schemaId);
    if (schema.encoding !== "ros2msg" || rec.messageEncoding !== "cdr") {
      throw new Error(`channel ${rec.topic}: ${schema.encoding}/${rec.messageEncoding}`);
    }
    const text = new TextDecoder().decode(schema.data);
    readers.set(rec.id, new MessageReader(parse(text, { ros2: true })));
  } else if (rec.type === "Message") {
    const ch = channels.get(rec.channelId);
    const message = readers.get(rec.channelId).readMessage(rec.data);
    process.stdout.write(JSON.stringify({
      topic: ch.topic, schema: schemas.get(ch.schemaId).name,
      typeHash: ch.metadata.get("topic_type_hash") ?? null,
      logTime: Number(rec.logTime), message: plain(message),
    }) + "\n");
    n += 1;
  }
}
if (!reader.done()) throw new Error("the MCAP file did not end cleanly");
process.stderr.write(`decoded ${n} messages\n`);

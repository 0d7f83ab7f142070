// Reads an MCAP file with the official TypeScript reader, @mcap/core (what Foxglove itself
// reads files with), and prints what it found as JSON, for test/ros/test_mcap_typescript.py:
//
//   node read_mcap.mjs FILE.mcap
//
// Two independent passes: McapStreamReader walks every record in file order with the chunk
// CRCs checked; McapIndexedReader reads the summary (schemas, channels, statistics, chunk and
// metadata indexes), then every message and metadata record through the indexes. The data
// section CRC and the summary CRC are recomputed here with node's zlib.
import { open, readFile } from "node:fs/promises";
import { crc32 } from "node:zlib";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";

const path = process.argv[2];
if (!path) {
  console.error("usage: node read_mcap.mjs FILE.mcap");
  process.exit(2);
}

const text = new TextDecoder("utf-8", { fatal: true });
const bytes = await readFile(path);

// Pass 1: the stream reader, every record in order.
const stream = new McapStreamReader({ validateCrcs: true });
stream.append(bytes);
const streamed = { records: {}, messages: {}, metadata: [], header: null, dataEnd: null, footer: null };
const topicOf = new Map();
for (let record; (record = stream.nextRecord()); ) {
  streamed.records[record.type] = (streamed.records[record.type] ?? 0) + 1;
  if (record.type === "Header") {
    streamed.header = { profile: record.profile, library: record.library };
  } else if (record.type === "Channel") {
    topicOf.set(record.id, record.topic);
  } else if (record.type === "Message") {
    const topic = topicOf.get(record.channelId);
    streamed.messages[topic] = (streamed.messages[topic] ?? 0) + 1;
  } else if (record.type === "Metadata") {
    streamed.metadata.push({ name: record.name, metadata: Object.fromEntries(record.metadata) });
  } else if (record.type === "DataEnd") {
    streamed.dataEnd = record.dataSectionCrc;
  } else if (record.type === "Footer") {
    streamed.footer = { summaryStart: Number(record.summaryStart), summaryCrc: record.summaryCrc };
  }
}
if (!stream.done()) {
  throw new Error(`the stream reader did not reach a valid end (${stream.bytesRemaining()} bytes left)`);
}

// Pass 2: the indexed reader, as Foxglove opens a file.
const handle = await open(path, "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, size) => {
    const buffer = new Uint8Array(Number(size));
    const { bytesRead } = await handle.read(buffer, 0, Number(size), Number(offset));
    if (bytesRead !== Number(size)) throw new Error(`short read at ${offset}`);
    return buffer;
  },
};
const reader = await McapIndexedReader.Initialize({ readable });
const channels = [...reader.channelsById.values()].map((channel) => {
  const schema = reader.schemasById.get(channel.schemaId);
  return {
    id: channel.id,
    topic: channel.topic,
    messageEncoding: channel.messageEncoding,
    metadata: Object.fromEntries(channel.metadata),
    schemaName: schema?.name ?? null,
    schemaEncoding: schema?.encoding ?? null,
    schema: schema ? text.decode(schema.data) : null,
  };
});
const messages = {};
let lastLogTime = -1n;
let outOfOrder = 0;
for await (const message of reader.readMessages({ validateCrcs: true })) {
  const topic = reader.channelsById.get(message.channelId).topic;
  messages[topic] = (messages[topic] ?? 0) + 1;
  if (message.logTime < lastLogTime) outOfOrder += 1;
  lastLogTime = message.logTime;
}
const metadata = [];
for await (const record of reader.readMetadata()) {
  metadata.push({ name: record.name, metadata: Object.fromEntries(record.metadata) });
}
await handle.close();
const stats = reader.statistics;
const summaryEnd = bytes.length - 8 - 4; // the footer's CRC covers the summary up to itself
const summaryStart = Number(reader.footer.summaryStart);

console.log(JSON.stringify({
  header: reader.header,
  channels,
  messages,
  metadata,
  metadataIndexes: reader.metadataIndexes.map((index) => index.name),
  statistics: stats && {
    messageCount: Number(stats.messageCount),
    schemaCount: stats.schemaCount,
    channelCount: stats.channelCount,
    metadataCount: stats.metadataCount,
    chunkCount: stats.chunkCount,
    channelMessageCounts: Object.fromEntries([...stats.channelMessageCounts].map(
      ([id, n]) => [reader.channelsById.get(id).topic, Number(n)])),
  },
  chunks: reader.chunkIndexes.length,
  outOfOrder,
  crc: {
    dataSection: { stored: streamed.dataEnd, computed: crc32(bytes.subarray(0, Number(reader.dataEndOffset))) },
    summary: { stored: reader.footer.summaryCrc, computed: summaryStart ? crc32(bytes.subarray(summaryStart, summaryEnd)) : null },
  },
  stream: streamed,
}));

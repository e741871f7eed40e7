// A foreign DAQ's log written by the TypeScript implementation of MCAP (@mcap/core's
// McapWriter): JSON messages under the DAQ's own topic names, a Foxglove-style time stamp
// {sec, nsec} in each. Input: a JSON file {topics: {name: {t_ns: [string], messages: [object]}}}.
import { McapWriter } from "@mcap/core";
import { open, readFile } from "node:fs/promises";

const [, , input, output] = process.argv;
const data = JSON.parse(await readFile(input, "utf8"));
const fh = await open(output, "w");
let position = 0n;
const writable = {
  position: () => position,
  write: async (buffer) => {
    await fh.write(buffer);
    position += BigInt(buffer.byteLength);
  },
};
const writer = new McapWriter({ writable, useStatistics: true, useChunks: true, useSummaryOffsets: true });
await writer.start({ profile: "", library: "acme-daq (@mcap/core)" });
const encoder = new TextEncoder();
const schemaId = await writer.registerSchema({
  name: "acme.Sample", encoding: "jsonschema", data: encoder.encode(JSON.stringify({ type: "object" })),
});
let sequence = 0;
for (const [topic, { t_ns, messages }] of Object.entries(data.topics)) {
  const channelId = await writer.registerChannel({ topic, messageEncoding: "json", schemaId, metadata: new Map() });
  for (let k = 0; k < messages.length; k++) {
    const t = BigInt(t_ns[k]);
    await writer.addMessage({ channelId, sequence: sequence++, logTime: t, publishTime: t,
                              data: encoder.encode(JSON.stringify(messages[k])) });
  }
}
await writer.end();
await fh.close();

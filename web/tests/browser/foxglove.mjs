// Foxglove's own WebSocket client (@foxglove/ws-protocol's FoxgloveClient over the `ws`
// package) against `taco foxglove`: connects, subscribes to the topics named on the command
// line once they are advertised, decodes each message with the schema the server advertised
// (protobufjs from the FileDescriptorSet, JSON.parse for JSON channels), then sends messages
// the server must refuse and checks that it says so and goes on. Prints one JSON report.
//
//   node foxglove.mjs URL COUNT TOPIC...

import wsProtocol from '@foxglove/ws-protocol';
import protobuf from 'protobufjs';
import 'protobufjs/ext/descriptor.js';
import WebSocket from 'ws';

const { FoxgloveClient } = wsProtocol; // a CommonJS package
const [url, countArg, ...topics] = process.argv.slice(2);
const want = Number(countArg);
const report = { serverInfo: null, channels: {}, messages: {}, statuses: [], after_refusals: 0 };
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const decoders = new Map(); // subscription id → { topic, decode }
let refusalsSent = false;

const timer = setTimeout(() => finish('timed out'), 30_000);

let finished = false;
function finish(error) {
  if (finished) return;
  finished = true;
  clearTimeout(timer);
  if (error) report.error = error;
  client.close();
  // Exit once the pipe has taken all of it: a large report outlives one write.
  process.stdout.write(`${JSON.stringify(report)}\n`, () => process.exit(0));
}

function decoderOf(channel) {
  if (channel.encoding === 'json') {
    const text = new TextDecoder();
    return (data) => JSON.parse(text.decode(data));
  }
  if (channel.encoding === 'protobuf' && channel.schemaEncoding === 'protobuf') {
    const root = protobuf.Root.fromDescriptor(Buffer.from(channel.schema, 'base64'));
    const type = root.lookupType(channel.schemaName);
    return (data) => type.toObject(type.decode(data), { longs: Number, bytes: Buffer });
  }
  throw new Error(`cannot decode ${channel.topic}: ${channel.encoding}/${channel.schemaEncoding}`);
}

// What the report keeps of a decoded message: images by size and length, the rest whole.
function summary(msg) {
  if (msg && msg.data instanceof Uint8Array) {
    return { ...msg, data: undefined, data_bytes: msg.data.length };
  }
  return msg;
}

function done() {
  return topics.every((t) => (report.messages[t] || []).length >= want);
}

client.on('serverInfo', (info) => { report.serverInfo = info; });
client.on('status', (s) => {
  report.statuses.push(s);
});
client.on('error', (e) => { report.errors = [...(report.errors || []), String(e && e.message)]; });
client.on('close', () => finish('closed by the server'));
client.on('advertise', (channels) => {
  for (const c of channels) {
    report.channels[c.topic] = { id: c.id, encoding: c.encoding, schemaName: c.schemaName, schemaEncoding: c.schemaEncoding };
    if (!topics.includes(c.topic)) continue;
    const id = client.subscribe(c.id);
    decoders.set(id, { topic: c.topic, decode: decoderOf(c) });
  }
});
client.on('message', ({ subscriptionId, timestamp, data }) => {
  const d = decoders.get(subscriptionId);
  if (!d) return;
  const list = (report.messages[d.topic] ||= []);
  if (refusalsSent) report.after_refusals += 1;
  if (list.length >= want) {
    if (refusalsSent && report.statuses.length >= 3) finish();
    return;
  }
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  list.push({ log_time_ns: String(timestamp), message: summary(d.decode(bytes)) });
  if (done() && !refusalsSent) {
    refusalsSent = true;
    // Three messages the server does not take: not JSON, an op it does not serve, a channel
    // that does not exist. Each must get a status; the messages must keep coming.
    ws.send('{not json');
    ws.send(JSON.stringify({ op: 'advertise', channels: [] }));
    ws.send(JSON.stringify({ op: 'subscribe', subscriptions: [{ id: 999, channelId: 99999 }] }));
  }
});

// The Foxglove WebSocket endpoint checked by Foxglove's own client library: `FoxgloveClient`
// from the npm package `@foxglove/ws-protocol` over `ws`, against a running server with
// streaming agents (the browser test's `tandem demo`). Every received payload is validated
// against the JSON Schema its channel advertised (ajv). `wrongOpcodeIsRefused` shows the same
// client rejecting a MessageData frame with a wrong opcode from a stand-in server.

import foxglove from "@foxglove/ws-protocol";
import AjvModule from "ajv";
import WebSocket, { WebSocketServer } from "ws";

// Both packages are CommonJS.
const { FoxgloveClient } = foxglove;
const Ajv = AjvModule.default ?? AjvModule;

const decoder = new TextDecoder();

/** Connect to `${base}api/v1/live/foxglove` with `token`, subscribe to every advertised channel
 *  for `seconds`, validate every message. Resolves `{ ok, detail }`. */
export async function foxgloveCheck(base, token, seconds = 4) {
  const url = base.replace(/^http/, "ws").replace(/\/?$/, "/") + "api/v1/live/foxglove";
  const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL], { headers: { authorization: `Bearer ${token}` } });
  const client = new FoxgloveClient({ ws });
  const ajv = new Ajv({ strict: false, allErrors: true });
  const channels = new Map();
  const validators = new Map();
  const bySub = new Map();
  const counts = new Map();
  const problems = [];
  let serverInfo = null;
  let protocol = null;
  ws.on("open", () => { protocol = ws.protocol; });
  client.on("serverInfo", (i) => { serverInfo = i; });
  client.on("error", (e) => problems.push(`error: ${e?.message ?? e}`));
  client.on("advertise", (list) => {
    for (const ch of list) {
      channels.set(ch.id, ch);
      if (ch.encoding !== "json" || ch.schemaEncoding !== "jsonschema") problems.push(`${ch.topic}: encoding ${ch.encoding}/${ch.schemaEncoding}`);
      try {
        const schema = JSON.parse(ch.schema);
        if (schema.type !== "object") problems.push(`${ch.topic}: schema type ${schema.type}`);
        validators.set(ch.id, ajv.compile(schema));
      } catch (e) {
        problems.push(`${ch.topic}: schema: ${e.message}`);
      }
      bySub.set(client.subscribe(ch.id), ch.id);
    }
  });
  client.on("message", ({ subscriptionId, data }) => {
    const chId = bySub.get(subscriptionId);
    const ch = channels.get(chId);
    if (!ch) { problems.push(`message on unknown subscription ${subscriptionId}`); return; }
    let payload;
    try {
      payload = JSON.parse(decoder.decode(data));
    } catch (e) {
      problems.push(`${ch.topic}: not JSON: ${e.message}`);
      return;
    }
    const validate = validators.get(chId);
    if (validate && !validate(payload)) problems.push(`${ch.topic}: ${ajv.errorsText(validate.errors)}`);
    counts.set(ch.topic, (counts.get(ch.topic) ?? 0) + 1);
  });
  await new Promise((r) => setTimeout(r, seconds * 1000));
  client.close();
  const telemetry = [...counts.entries()].filter(([t]) => t.endsWith("/telemetry"));
  const total = [...counts.values()].reduce((a, b) => a + b, 0);
  const ok = protocol === FoxgloveClient.SUPPORTED_SUBPROTOCOL && serverInfo !== null && channels.size > 0
    && telemetry.length > 0 && problems.length === 0;
  return {
    ok,
    detail: `subprotocol ${protocol}; ${channels.size} channels; ${total} messages, all valid against their schemas` +
      ` (${telemetry.map(([t, n]) => `${t}: ${n}`).join(", ")})` + (problems.length ? `; problems: ${problems.slice(0, 5).join("; ")}` : ""),
  };
}

/** A stand-in server sends a MessageData frame with opcode 0x7f: FoxgloveClient must refuse it. */
export async function wrongOpcodeIsRefused() {
  const wss = new WebSocketServer({ port: 0, handleProtocols: (p) => (p.has(FoxgloveClient.SUPPORTED_SUBPROTOCOL) ? FoxgloveClient.SUPPORTED_SUBPROTOCOL : false) });
  await new Promise((r) => wss.once("listening", r));
  wss.on("connection", (sock) => {
    sock.send(JSON.stringify({ op: "serverInfo", name: "broken", capabilities: [], supportedEncodings: ["json"] }));
    const frame = Buffer.alloc(15);
    frame[0] = 0x7f; // not MessageData (0x01)
    frame.write("{}", 13);
    sock.send(frame);
  });
  const { port } = wss.address();
  const ws = new WebSocket(`ws://127.0.0.1:${port}`, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  const client = new FoxgloveClient({ ws });
  const error = await new Promise((resolve) => {
    client.on("error", (e) => resolve(e?.message ?? String(e)));
    client.on("message", () => resolve(null));
    setTimeout(() => resolve(null), 3000);
  });
  client.close();
  await new Promise((r) => wss.close(r));
  return { ok: error !== null, detail: error ?? "the frame was accepted" };
}

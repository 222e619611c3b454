#!/usr/bin/env node
// A Foxglove WebSocket client built on Foxglove's own client library,
// @foxglove/ws-protocol (the one Lichtblick and many dashboards use), which offers
// only the subprotocol "foxglove.websocket.v1". It connects to a rig run's live
// view, subscribes to every channel as it is advertised and counts what it receives;
// every message of a JSON channel must parse.
//
//   NODE_PATH=.../node_modules node tests/foxglove_ws_protocol_check.js ws://127.0.0.1:8765 \
//       --require rig/v3/wheelbot/state ...
//
// Prints the negotiated subprotocol, the server's name and one line per channel
// (topic, schema name, messages received); exits non-zero on an error event, a
// message that does not parse, or a required topic without a message when the
// server closes the connection (the end of the run) or --timeout-s passes. It leaves
// when every required topic has had a message and nothing came for 2 s.
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const args = process.argv.slice(2);
const url = args[0];
const required = [];
let timeoutS = 120;
for (let i = 1; i < args.length; i++) {
  if (args[i] === "--require") required.push(args[++i]);
  else if (args[i] === "--timeout-s") timeoutS = Number(args[++i]);
  else throw new Error(`unknown argument ${args[i]}`);
}
const started = Date.now();
const problems = [];
const channels = new Map(); // channel id -> {topic, schemaName, encoding}
const subs = new Map(); // subscription id -> channel id
const counts = new Map(); // topic -> messages
let last = Date.now();
let serverName = null;
const decoder = new TextDecoder();

function finish(why) {
  for (const t of required) {
    if (!(counts.get(t) > 0)) problems.push(`no message on ${t} (${why})`);
  }
  for (const c of channels.values()) {
    console.log(`${c.topic}\t${c.schemaName}\t${counts.get(c.topic) ?? 0}`);
  }
  for (const p of problems) console.log(`problem: ${p}`);
  process.exit(problems.length ? 1 : 0);
}

function connect() {
  const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
  let opened = false;
  ws.on("error", (e) => {
    // The server may not be up yet: try again until the deadline.
    if (!opened && (Date.now() - started) / 1000 < timeoutS) {
      setTimeout(connect, 100);
    } else {
      problems.push(`websocket: ${e.message}`);
      finish("websocket error");
    }
  });
  ws.on("open", () => {
    opened = true;
    console.log(`subprotocol ${ws.protocol}`);
    if (ws.protocol !== FoxgloveClient.SUPPORTED_SUBPROTOCOL) problems.push(`negotiated ${ws.protocol}`);
  });
  const client = new FoxgloveClient({ ws });
  client.on("error", (e) => problems.push(`client: ${e && e.message}`));
  client.on("serverInfo", (info) => {
    serverName = info.name;
    console.log(`server ${serverName}: ${JSON.stringify(info.capabilities)}`);
  });
  client.on("advertise", (list) => {
    for (const c of list) {
      channels.set(c.id, { topic: c.topic, schemaName: c.schemaName, encoding: c.encoding });
      subs.set(client.subscribe(c.id), c.id);
    }
  });
  client.on("message", ({ subscriptionId, data }) => {
    last = Date.now();
    const c = channels.get(subs.get(subscriptionId));
    if (!c) {
      problems.push(`a message of unknown subscription ${subscriptionId}`);
      return;
    }
    counts.set(c.topic, (counts.get(c.topic) ?? 0) + 1);
    if (c.encoding === "json") {
      try {
        JSON.parse(decoder.decode(data));
      } catch (e) {
        problems.push(`${c.topic}: a message that is no JSON: ${e.message}`);
      }
    }
  });
  client.on("close", () => {
    if (opened) finish("the server closed the connection");
  });
}

setInterval(() => {
  const seenAll = required.every((t) => counts.get(t) > 0);
  if (required.length && seenAll && Date.now() - last > 2000) finish("done");
  if ((Date.now() - started) / 1000 > timeoutS) finish("timeout");
}, 200);
connect();

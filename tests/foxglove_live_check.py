#!/usr/bin/env python3
"""A Foxglove WebSocket client (protocol foxglove.sdk.v1, the `websockets` package):
connects to a rig run's live view, subscribes to every channel as it is advertised,
and checks what it receives: every channel's encoding is JSON with a JSON Schema,
every `foxglove.*` schema is Foxglove's own (assets/foxglove-schemas) and every
message parses, the first --validate of each channel validated against its schema.

    python3 tests/foxglove_live_check.py ws://127.0.0.1:8765 --require rig/v3/wheelbot/state ...

Prints one line per channel (topic, schema name, messages received) and exits
non-zero on a problem, or when a required topic got no message before the server
closed the connection (the end of the run) or --timeout-s passed. It leaves when
every required topic has had a message and nothing came for --quiet-s.
"""
import argparse
import json
import pathlib
import struct
import sys
import time

import jsonschema
from websockets.sync.client import connect

REPO = pathlib.Path(__file__).resolve().parent.parent
OFFICIAL = REPO / "assets" / "foxglove-schemas"


def main():
    p = argparse.ArgumentParser()
    p.add_argument("url")
    p.add_argument("--require", action="append", default=[])
    p.add_argument("--timeout-s", type=float, default=120)
    p.add_argument("--validate", type=int, default=200, help="messages validated per channel")
    p.add_argument("--quiet-s", type=float, default=2.0,
                   help="leave once every required topic was seen and nothing came for this long")
    a = p.parse_args()
    problems = []
    channels, validators, counts, subs = {}, {}, {}, {}
    server_name = None
    deadline = time.monotonic() + a.timeout_s
    while True:  # the server may not be up yet
        try:
            ws = connect(a.url, subprotocols=["foxglove.sdk.v1"], max_size=None, open_timeout=30)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    with ws:
        next_sub = 1
        last = time.monotonic()
        while time.monotonic() < deadline:
            try:
                frame = ws.recv(timeout=0.2)
                last = time.monotonic()
            except TimeoutError:
                seen_all = all(counts.get(t, 0) > 0 for t in a.require)
                if a.require and seen_all and time.monotonic() - last > a.quiet_s:
                    break
                continue
            except Exception:  # the server closed: the run is over
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    server_name = msg.get("name")
                elif msg["op"] == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                        if ch["encoding"] != "json" or ch.get("schemaEncoding") != "jsonschema":
                            problems.append(f"{ch['topic']}: encoding {ch['encoding']}/{ch.get('schemaEncoding')}")
                            continue
                        schema = json.loads(ch["schema"])
                        name = ch["schemaName"]
                        if name.startswith("foxglove."):
                            official = json.loads((OFFICIAL / f"{name.split('.', 1)[1]}.json").read_text())
                            if schema != official:
                                problems.append(f"{ch['topic']}: {name} is not Foxglove's schema")
                        validators[ch["id"]] = jsonschema.Draft7Validator(schema)
                        subs[next_sub] = ch["id"]
                        new.append({"id": next_sub, "channelId": ch["id"]})
                        next_sub += 1
                    if new:
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            # Binary: opcode 1 (message data), subscription id u32, log time u64, payload.
            if frame[0] != 1:
                continue
            sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
            cid = subs.get(sub_id)
            if cid is None:
                problems.append(f"message for unknown subscription {sub_id}")
                continue
            topic = channels[cid]["topic"]
            counts[topic] = counts.get(topic, 0) + 1
            try:
                obj = json.loads(frame[13:])
            except ValueError as e:
                problems.append(f"{topic}: not JSON: {e}")
                continue
            errors = list(validators[cid].iter_errors(obj)) if counts[topic] <= a.validate else []
            if errors and len(problems) < 30:
                problems.append(f"{topic}: invalid message: {errors[0].message}")
    for cid, ch in sorted(channels.items()):
        print(f"{ch['topic']}\t{ch.get('schemaName')}\t{counts.get(ch['topic'], 0)}")
    print(f"server {server_name}: {len(channels)} channels, {sum(counts.values())} messages")
    for t in a.require:
        if counts.get(t, 0) == 0:
            problems.append(f"no message on {t}")
    for problem in problems[:30]:
        print(f"problem: {problem}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())

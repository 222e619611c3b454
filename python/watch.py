#!/usr/bin/env python3
"""Watches a running rig from Python: subscribes to a robot's keys with eclipse-zenoh,
decodes every sample with rig_wire (choosing the message by the sample's encoding)
and prints one JSON object per message on stdout.

    pip install eclipse-zenoh==1.10.2
    python3 python/watch.py --config observer.json5 --robot wheelbot

With the certificates of `rig certs` use the observer's config (observer.json5): it
may subscribe to everything and put nothing. The watch ends at the plant's final
SimStatus (--until-finished), after --timeout-s, or on Ctrl-C, and then prints a
summary line on stderr. It exits 1 if a sample did not decode, carried an encoding
other than its message's, or did not re-encode to the bytes received.
"""

import argparse
import json
import queue
import sys
import time

import zenoh

import rig_wire


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="Zenoh config file (JSON5); default: Zenoh's peer defaults")
    p.add_argument("--connect", action="append", default=[], help="endpoint to connect to (repeatable)")
    p.add_argument("--robot", default="wheelbot")
    p.add_argument("--timeout-s", type=float, default=60.0)
    p.add_argument("--until-finished", action="store_true", help="stop at the plant's final SimStatus")
    p.add_argument("--messages", default=",".join(rig_wire.MESSAGES), help="comma-separated messages to print")
    a = p.parse_args()
    shown = set(a.messages.split(","))

    conf = zenoh.Config.from_file(a.config) if a.config else zenoh.Config()
    if a.connect:
        conf.insert_json5("connect/endpoints", json.dumps(a.connect))
    samples = queue.Queue()
    counts, problems = {}, []
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(
            rig_wire.key(a.robot, "**"),
            lambda s: samples.put((str(s.key_expr), str(s.encoding), s.payload.to_bytes())),
        )
        deadline = time.monotonic() + a.timeout_s
        finished = False
        while not finished and time.monotonic() < deadline:
            try:
                key, enc, data = samples.get(timeout=0.1)
            except queue.Empty:
                continue
            if "/alive/" in key:
                continue
            try:
                name, msg = rig_wire.decode_sample(enc, data)
            except rig_wire.WireError as e:
                problems.append(f"{key} ({enc}): {e}")
                continue
            if rig_wire.message_of_key(key) != name:
                problems.append(f"{key}: encoding {enc} names {name}")
            if rig_wire.encode(name, msg) != data:
                problems.append(f"{key}: {name} does not re-encode to the bytes received")
            counts[name] = counts.get(name, 0) + 1
            if name in shown:
                print(json.dumps({"key": key, "encoding": enc, "message": name, "value": msg}), flush=True)
            if a.until_finished and name == "SimStatus" and msg["phase"] != "Running":
                finished = True
        sub.undeclare()
    print(f"watch: {sum(counts.values())} messages {json.dumps(counts, sort_keys=True)}; "
          f"{len(problems)} problems", file=sys.stderr)
    for problem in problems[:20]:
        print(f"watch: {problem}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Independent decoder of CANopen traffic in a `candump -L` log.

Written from CiA 301 and CiA 402, sharing no code with can-bridge: the predefined
connection set (NMT 0x000, EMCY 0x080 + id, TPDOs 0x180/0x280/0x380/0x480 + id, RPDOs
0x200/0x300/0x400/0x500 + id, SDO 0x580/0x600 + id, heartbeat 0x700 + id). Every frame
must be valid for its function code. For every node the master brought up, the
bring-up must be in this order:

  NMT pre-operational → the PDO configuration SDOs (0x1400–0x1BFF) → NMT start →
  the mode (0x6060) → controlword 6 → 7 → 0xF → RPDOs

and, before NMT start, the drive's watch of its master: a heartbeat consumer
(0x1016:01: the producer's node id in bits 16-23, a time in ms in bits 0-15) naming a
node that is heard beating in OPERATIONAL, and the abort connection option (0x6007)
set to an action (1 fault, 2 disable voltage, 3 quick stop).

Prints what it saw per node and `bring-up in order: node N` for each; exits non-zero
on the first bad frame or a bring-up out of order.

    python3 tests/vcan/decode_canopen.py candump.log
"""
import re
import struct
import sys

LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]{3})#(R\d?|[0-9A-F]*)$")
NMT_STATES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}
NMT_COMMANDS = {0x01: "start", 0x02: "stop", 0x80: "pre-operational", 0x81: "reset node", 0x82: "reset communication"}


def fail(what, line):
    sys.exit(f"invalid CANopen frame ({what}): {line}")


def decode(cob, data, line):
    """(node, event) of one frame, event a tuple naming what it is."""
    fn, node = cob & 0x780, cob & 0x7F
    if cob == 0x000:
        if len(data) != 2 or data[0] not in NMT_COMMANDS:
            fail("NMT is a known command and a node", line)
        return data[1], ("nmt", NMT_COMMANDS[data[0]])
    if cob == 0x080:
        return None, ("sync",)
    if node == 0:
        fail("node 0 is no node", line)
    if fn == 0x700:
        if len(data) != 1 or data[0] not in NMT_STATES:
            fail("a heartbeat is one byte of a CiA 301 state", line)
        return node, ("heartbeat", NMT_STATES[data[0]])
    if fn == 0x080:
        if len(data) != 8:
            fail("an EMCY is 8 bytes", line)
        return node, ("emcy", struct.unpack_from("<H", data)[0])
    if fn in (0x580, 0x600):
        if len(data) != 8:
            fail("an SDO is 8 bytes", line)
        cmd = data[0]
        index, sub = struct.unpack_from("<HB", data, 1)
        if fn == 0x600 and cmd & 0xE3 == 0x23:  # expedited download with size
            n = 4 - ((cmd >> 2) & 3)
            value = int.from_bytes(data[4 : 4 + n], "little")
            return node, ("sdo write", index, sub, value)
        if fn == 0x600 and cmd == 0x40:
            return node, ("sdo read", index, sub)
        if cmd == 0x80:
            return node, ("sdo abort", index, sub, struct.unpack_from("<I", data, 4)[0])
        return node, ("sdo", fn, cmd, index, sub)
    if fn in (0x200, 0x300, 0x400, 0x500):
        return node, ("rpdo", fn, data)
    if fn in (0x180, 0x280, 0x380, 0x480):
        return node, ("tpdo", fn, data)
    fail(f"function code 0x{fn:03X} is none of the predefined set's", line)


def check_bring_up(node, events):
    """The index in `events` of each step, in order, or an error."""
    at = 0

    def find(what, pred):
        nonlocal at
        for i in range(at, len(events)):
            if pred(events[i]):
                at = i + 1
                return i
        sys.exit(f"node {node}: no {what} after event {at}: {events[at:at + 40]}")

    find("NMT pre-operational", lambda e: e == ("nmt", "pre-operational"))
    find("PDO configuration SDO", lambda e: e[0] == "sdo write" and 0x1400 <= e[1] <= 0x1BFF)
    last_pdo_cfg = max(i for i, e in enumerate(events) if e[0] == "sdo write" and 0x1400 <= e[1] <= 0x1BFF)
    start = find("NMT start", lambda e: e == ("nmt", "start"))
    if last_pdo_cfg > start:
        # A later bring-up (a restart) configures again: only the first one is checked.
        first_after = [i for i, e in enumerate(events) if i > start and e == ("nmt", "pre-operational")]
        if not first_after or last_pdo_cfg < first_after[0]:
            sys.exit(f"node {node}: PDO configuration after NMT start")
    before_start = events[:start]
    consumers = [e[3] for e in before_start if e[:3] == ("sdo write", 0x1016, 1)]
    if not consumers or not (consumers[-1] & 0xFFFF) or not (consumers[-1] >> 16) & 0xFF:
        sys.exit(f"node {node}: no heartbeat consumer (0x1016:01) before NMT start: {consumers}")
    options = [e[3] for e in before_start if e[:3] == ("sdo write", 0x6007, 0)]
    if not options or options[-1] not in (1, 2, 3):
        sys.exit(f"node {node}: no abort connection option (0x6007) before NMT start: {options}")
    find("the mode 0x6060", lambda e: e[:3] == ("sdo write", 0x6060, 0))
    for cw in (0x06, 0x07, 0x0F):
        find(f"controlword 0x{cw:X}", lambda e, cw=cw: e == ("sdo write", 0x6040, 0, cw))
    find("an RPDO", lambda e: e[0] == "rpdo")


def main(path):
    with open(path) as f:
        lines = [l.strip() for l in f if l.strip()]
    if not lines:
        sys.exit(f"empty log: {path}")
    per_node = {}
    for line in lines:
        m = LINE.match(line)
        if not m:
            fail("not a candump -L line with an 11-bit id", line)
        cob, payload = int(m.group(3), 16), m.group(4)
        if payload.startswith("R"):
            continue  # remote frames: node guarding, none here
        data = bytes.fromhex(payload)
        if len(data) > 8:
            fail("more than 8 bytes", line)
        node, event = decode(cob, data, line)
        if node is not None:
            per_node.setdefault(node, []).append(event)
    brought_up = [n for n, ev in per_node.items() if ("nmt", "pre-operational") in ev]
    if not brought_up:
        sys.exit("no node was brought up (no NMT pre-operational)")
    for node in sorted(per_node):
        ev = per_node[node]
        kinds = {}
        for e in ev:
            kinds[e[0]] = kinds.get(e[0], 0) + 1
        print(f"node {node}: " + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())))
        aborts = [e for e in ev if e[0] == "sdo abort"]
        if aborts:
            sys.exit(f"node {node}: SDO aborts {aborts}")
    for node in sorted(brought_up):
        check_bring_up(node, per_node[node])
        entry = [e[3] for e in per_node[node] if e[:3] == ("sdo write", 0x1016, 1)][-1]
        master, ms = (entry >> 16) & 0xFF, entry & 0xFFFF
        if ("heartbeat", "operational") not in per_node.get(master, []):
            sys.exit(f"node {node} watches node {master}'s heartbeat, which is never heard")
        print(f"bring-up in order: node {node} (watching node {master}'s heartbeat, {ms} ms)")
    print(f"all valid CANopen ({len(lines)} frames)")


if __name__ == "__main__":
    main(sys.argv[1])

#!/usr/bin/env python3
"""Independent decoder of ODrive CANSimple traffic in a `candump -L` log.

Written from ODrive's protocol documentation, sharing no code with can-bridge:
id = node_id << 5 | cmd_id, little-endian payloads. Every frame in the log must be a
valid CANSimple frame of the commands the rig uses, with the right length and sane
values; prints a count per (node, command) and exits non-zero on the first bad frame.

    python3 tests/vcan/decode_cansimple.py candump.log
"""
import math
import re
import struct
import sys
from collections import Counter

# cmd_id: (name, payload length, struct format or None)
COMMANDS = {
    0x01: ("Heartbeat", 8, "<IBBBB"),
    0x02: ("Estop", 0, None),
    0x07: ("Set_Axis_State", 4, "<I"),
    0x09: ("Get_Encoder_Estimates", 8, "<ff"),
    0x0B: ("Set_Controller_Mode", 8, "<II"),
    0x0D: ("Set_Input_Vel", 8, "<ff"),
    0x18: ("Clear_Errors", 0, None),
}
AXIS_STATES = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13}
LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]{3})#(R\d?|[0-9A-F]*)$")


def check(ok, what, line):
    if not ok:
        sys.exit(f"invalid CANSimple frame ({what}): {line}")


def main(path):
    counts = Counter()
    with open(path) as f:
        lines = [l.strip() for l in f if l.strip()]
    check(lines, "empty log", path)
    for line in lines:
        m = LINE.match(line)
        check(m, "not a candump -L line with an 11-bit id", line)
        can_id = int(m.group(3), 16)
        node, cmd = can_id >> 5, can_id & 0x1F
        check(cmd in COMMANDS, f"unknown command {cmd:#x}", line)
        name, length, fmt = COMMANDS[cmd]
        data = m.group(4)
        if data.startswith("R"):
            check(cmd == 0x09, "remote request for a command that has none", line)
            counts[(node, name + " (RTR)")] += 1
            continue
        payload = bytes.fromhex(data)
        check(len(payload) == length, f"{name} with {len(payload)} bytes, expected {length}", line)
        if fmt:
            values = struct.unpack(fmt, payload)
            if name == "Heartbeat":
                check(values[1] in AXIS_STATES, f"axis state {values[1]}", line)
                check(values[4] == 0, "reserved byte set", line)
            elif name == "Set_Axis_State":
                check(values[0] in (1, 8), f"requested state {values[0]} (the rig asks for 1 or 8)", line)
            elif name == "Set_Controller_Mode":
                check(values == (2, 1) or values == (2, 2), f"control/input mode {values}", line)
            else:
                check(all(math.isfinite(v) for v in values), "non-finite float", line)
        counts[(node, name)] += 1
    for (node, name), n in sorted(counts.items()):
        print(f"node {node} {name}: {n}")
    print(f"{len(lines)} frames, all valid CANSimple")


if __name__ == "__main__":
    main(sys.argv[1])

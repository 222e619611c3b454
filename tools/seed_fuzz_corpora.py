#!/usr/bin/env python3
"""Writes the seed inputs of the fuzz corpora (fuzz/corpus/<target>/): messages in
the wire format of WIRE.md, CANSimple and CANopen frames in the fuzz targets' 12-byte
layout (id, RTR, length, 8 data bytes), and the shipped config files. libFuzzer grows
the corpora from these; fuzz-bodies' test replays whatever is committed.

    python3 tools/seed_fuzz_corpora.py
"""
import glob
import os
import shutil
import struct

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
CORPUS = os.path.join(ROOT, "fuzz", "corpus")
MAJOR = 3


def varint(v):
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        out.append(b | (0x80 if v else 0))
        if not v:
            return bytes(out)


def header(seq, stamp, clock, role, instance):
    return varint(seq) + varint(stamp) + varint(clock) + varint(role) + varint(instance)


def frame(cob, data, rtr=False):
    d = bytes(data).ljust(8, b"\0")
    return struct.pack("<HBB", cob, 1 if rtr else 0, len(data)) + d


def write(target, name, data):
    with open(os.path.join(CORPUS, target, name), "wb") as f:
        f.write(data)


def main():
    h = header(7, 1_000_000, 1, 0, 42)
    write("proto_messages", "wheel_command", bytes([MAJOR]) + h + varint(6) + struct.pack("<dd", 1.5, -2.25))
    write("proto_messages", "robot_state", bytes([MAJOR]) + h + struct.pack("<ddddd", 2.0, -1.0, 1.57, 3.0, 2.5))
    write("proto_messages", "estop", bytes([MAJOR]) + h + b"\x01")
    write("proto_messages", "sim_control", bytes([MAJOR]) + h + varint(1))
    write("proto_messages", "bad_version", bytes([9]) + h)
    write("proto_messages", "truncated", bytes([MAJOR]) + h[:3])

    # ODrive CANSimple: id = node << 5 | cmd.
    write("cansimple_frames", "heartbeat", frame(0 << 5 | 0x01, struct.pack("<IBBBB", 0, 8, 0, 0, 0)))
    write("cansimple_frames", "encoder", frame(1 << 5 | 0x09, struct.pack("<ff", 12.5, -3.0)))
    write("cansimple_frames", "set_input_vel", frame(1 << 5 | 0x0D, struct.pack("<ff", 1.0, 0.0)))
    write("cansimple_frames", "estop_rtr", frame(0 << 5 | 0x02, b"", rtr=True))
    write("cansimple_frames", "short", frame(0 << 5 | 0x09, b"\x01\x02"))

    c = "canopen_frames"
    write(c, "boot_and_heartbeats", frame(0x701, b"\x00") + frame(0x701, b"\x7f") + frame(0x701, b"\x05"))
    write(c, "sdo_expedited_upload", frame(0x581, bytes([0x4B, 0x41, 0x60, 0, 0x37, 0x02, 0, 0])))
    write(c, "sdo_segmented_upload", frame(0x581, bytes([0x41, 0x41, 0x60, 0, 20, 0, 0, 0]))
          + frame(0x581, bytes([0x00, 1, 2, 3, 4, 5, 6, 7])) + frame(0x581, bytes([0x10, 1, 2, 3, 4, 5, 6, 7]))
          + frame(0x581, bytes([0x07, 1, 2, 3, 4, 5, 6, 7])))
    write(c, "sdo_download_answers", frame(0x581, bytes([0x60, 0x41, 0x60, 0, 0, 0, 0, 0]))
          + frame(0x581, bytes([0x20, 0, 0, 0, 0, 0, 0, 0])) + frame(0x581, bytes([0x30, 0, 0, 0, 0, 0, 0, 0])))
    write(c, "sdo_abort", frame(0x581, bytes([0x80, 0x41, 0x60, 0, 0x00, 0x00, 0x02, 0x06])))
    write(c, "emcy", frame(0x081, struct.pack("<HB5s", 0xFF00, 1, b"\0" * 5)) + frame(0x081, b"\0" * 8))
    write(c, "master_to_device", frame(0x000, b"\x80\x01") + frame(0x601, bytes([0x2B, 0x17, 0x10, 0, 100, 0, 0, 0]))
          + frame(0x601, bytes([0x23, 0x00, 0x18, 1, 0x81, 0x01, 0, 0x80]))
          + frame(0x601, bytes([0x2F, 0x00, 0x1A, 0, 0, 0, 0, 0]))
          + frame(0x601, bytes([0x23, 0x00, 0x1A, 1, 0x20, 0x00, 0x6C, 0x60]))
          + frame(0x000, b"\x01\x01") + frame(0x601, bytes([0x2F, 0x60, 0x60, 0, 3, 0, 0, 0]))
          + frame(0x601, bytes([0x2B, 0x40, 0x60, 0, 6, 0, 0, 0])) + frame(0x601, bytes([0x2B, 0x40, 0x60, 0, 7, 0, 0, 0]))
          + frame(0x601, bytes([0x2B, 0x40, 0x60, 0, 0xF, 0, 0, 0]))
          + frame(0x201, struct.pack("<Hhh", 0xF, 100, -200)))
    write(c, "tpdo", frame(0x181, struct.pack("<Hi", 0x0237, 4096)) + frame(0x181, b"\x37\x02"))

    for pattern in ("deploy/scenarios/*.toml", "deploy/can/*.toml", "deploy/scenarios/*.fis", "deploy/scenarios/fuzzy/*"):
        for f in glob.glob(os.path.join(ROOT, pattern)):
            if os.path.isfile(f):
                shutil.copy(f, os.path.join(CORPUS, "config_loaders", os.path.basename(f)))
    print("seeded", CORPUS)


if __name__ == "__main__":
    main()

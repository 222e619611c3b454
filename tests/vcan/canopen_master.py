#!/usr/bin/env python3
"""A plain python-canopen master (PyPI `canopen` 2.4, on python-can's socketcan
interface) against the rig's emulated CiA 402 drives, with its own empty object
dictionary and no EDS: nothing here is the rig's code.

    canopen_master.py IFACE VIRTUAL_DRIVE_BINARY NODE [NODE ...]
    canopen_master.py --zlac8015d IFACE VIRTUAL_DRIVE_BINARY NODE

Starts `virtual-drive --drive cia402 --can IFACE --nodes NODE,...` itself (after the
master listens, so it sees the boot-ups) and checks, for every node: the boot-up
message, a heartbeat in PRE-OPERATIONAL, device type 0x1000 = profile 402, the CiA 402
state machine driven by SDO (controlword 6 -> 7 -> 0xF with the statusword's states),
a target velocity 0x60FF read back in 0x606C (the same unit), a position 0x6064 that
increases while driving, and SDO abort 0x06020000 for an object the drive has not.
With --zlac8015d, one node with two motors (`--drive zlac8015d`): the same, with the
per-motor objects on sub-indices 1 (left) and 2 (right), and 0x60FF:03 setting both
targets at once (left in the low 16 bits, right in the high).
Prints one line per check and exits 1 on the first that fails.
"""
import struct
import subprocess
import sys
import time

import canopen


def check(what, ok, detail=""):
    print(f"{'ok' if ok else 'FAILED'}: {what}{': ' + str(detail) if detail else ''}", flush=True)
    if not ok:
        raise SystemExit(1)


def state_of(sw):
    # CiA 402 table 30, read by the test, not by the rig.
    if sw & 0x4F == 0x40:
        return "SWITCH ON DISABLED"
    return {0x21: "READY TO SWITCH ON", 0x23: "SWITCHED ON", 0x27: "OPERATION ENABLED",
            0x07: "QUICK STOP ACTIVE"}.get(sw & 0x6F, "FAULT" if sw & 0x4F == 0x08 else f"0x{sw:04X}")


def main():
    args = sys.argv[1:]
    zlac = args[0] == "--zlac8015d"
    if zlac:
        args = args[1:]
    iface, drive_bin, nodes = args[0], args[1], [int(n) for n in args[2:]]
    network = canopen.Network()
    network.connect(interface="socketcan", channel=iface)
    remotes = {n: network.add_node(n, canopen.ObjectDictionary()) for n in nodes}
    booted = set()
    for n in nodes:
        network.subscribe(0x700 + n, lambda cob, data, ts: booted.add(cob - 0x700) if data == b"\x00" else None)
    kind = "zlac8015d" if zlac else "cia402"
    drive = subprocess.Popen([drive_bin, "--drive", kind, "--can", iface, "--nodes", ",".join(map(str, nodes)),
                              "--heartbeat-period-s", "0.1"])
    try:
        deadline = time.monotonic() + 20
        while booted != set(nodes) and time.monotonic() < deadline:
            time.sleep(0.05)
        check("boot-up of every node", booted == set(nodes), sorted(booted))
        for n, node in remotes.items():
            state = node.nmt.wait_for_heartbeat(timeout=5)
            check(f"node {n} heartbeat", state == "PRE-OPERATIONAL", state)
            dt = struct.unpack("<I", node.sdo.upload(0x1000, 0))[0]
            check(f"node {n} device type 0x1000", dt & 0xFFFF == 402, hex(dt))
            node.sdo.download(0x6060, 0, struct.pack("<b", 3))
            check(f"node {n} mode 0x6061", struct.unpack("<b", node.sdo.upload(0x6061, 0))[0] == 3)
            for cw, want in [(0x06, "READY TO SWITCH ON"), (0x07, "SWITCHED ON"), (0x0F, "OPERATION ENABLED")]:
                node.sdo.download(0x6040, 0, struct.pack("<H", cw))
                sw = struct.unpack("<H", node.sdo.upload(0x6041, 0))[0]
                check(f"node {n} controlword 0x{cw:02X}", state_of(sw) == want, f"statusword 0x{sw:04X}")
            channels = [1, 2] if zlac else [0]
            for ch in channels:
                node.sdo.download(0x60FF, ch, struct.pack("<i", 1000 * (ch + n)))
            time.sleep(0.3)
            for ch in channels:
                vel = struct.unpack("<i", node.sdo.upload(0x606C, ch))[0]
                check(f"node {n}:{ch} 0x60FF -> 0x606C", vel == 1000 * (ch + n), vel)
                p1 = struct.unpack("<i", node.sdo.upload(0x6064, ch))[0]
                time.sleep(0.2)
                p2 = struct.unpack("<i", node.sdo.upload(0x6064, ch))[0]
                check(f"node {n}:{ch} position increases while driving", p2 > p1 > 0, (p1, p2))
            if zlac:
                # Both targets in one write: left 300 (low 16 bits), right -400 (high).
                node.sdo.download(0x60FF, 3, struct.pack("<hh", 300, -400))
                time.sleep(0.3)
                vels = [struct.unpack("<i", node.sdo.upload(0x606C, ch))[0] for ch in (1, 2)]
                check(f"node {n} 0x60FF:03 sets both motors", vels == [300, -400], vels)
            try:
                node.sdo.upload(0x2000, 0)
                check(f"node {n} abort for a missing object", False, "no abort")
            except canopen.SdoAbortedError as e:
                check(f"node {n} abort for a missing object", e.code == 0x06020000, hex(e.code))
            node.sdo.download(0x6040, 0, struct.pack("<H", 0x00))
        # python-can's periodic sends go through the kernel's CAN broadcast manager.
        import can
        with can.Bus(interface="socketcan", channel=iface) as tx, can.Bus(interface="socketcan", channel=iface) as rx:
            task = tx.send_periodic(can.Message(arbitration_id=0x7E5, data=[1, 2], is_extended_id=False), 0.01)
            got, end = 0, time.monotonic() + 0.5
            while time.monotonic() < end:
                m = rx.recv(timeout=0.1)
                got += m is not None and m.arbitration_id == 0x7E5
            task.stop()
        check("periodic sends through CAN_BCM", got >= 10, f"{got} frames in 0.5 s")
        print("canopen master: all checks passed", flush=True)
    finally:
        drive.terminate()
        drive.wait(timeout=10)
        network.disconnect()


if __name__ == "__main__":
    main()

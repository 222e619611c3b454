#!/usr/bin/env python3
"""python-canopen's CiA 402 master (`canopen.BaseNode402`, PyPI `canopen` 2.4, on
python-can's socketcan interface), with the rig's shipped EDS, against the rig's
emulated drives: nothing here is the rig's code but the EDS under test.

    canopen_402.py IFACE VIRTUAL_DRIVE_BINARY EDS NODE [NODE ...]
    canopen_402.py --zlac8015d IFACE VIRTUAL_DRIVE_BINARY EDS NODE

Starts `virtual-drive --drive cia402|zlac8015d` itself and, for every node:
configures its TPDOs' event timer through python-canopen's PDO writes; brings it to
OPERATION ENABLED in profile velocity with `BaseNode402` (its state machine, by RPDO
and TPDO); sets a target velocity by RPDO and by SDO, reads each back by SDO, and sees
the drive reach it within the lag in its TPDO; faults it (the emulation's fault
trigger, 0x2FFF), sees the EMCY and FAULT, and resets it, checking that the fault
cleared (python-canopen's reset does not). With --zlac8015d, one node, both motors:
the combined target 0x60FF:03 by RPDO (left low 16 bits, right high), the per-motor
targets 0x60FF:01/02 by SDO, velocities 0x606C:01/02 by TPDO.
Prints one line per check and exits 1 on the first that fails.
"""
import struct
import subprocess
import sys
import time

import canopen

LAG_S = 0.05


def check(what, ok, detail=""):
    print(f"{'ok' if ok else 'FAILED'}: {what}{': ' + str(detail) if detail else ''}", flush=True)
    if not ok:
        raise SystemExit(1)


def until(pred, within_s):
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def enable(node, n):
    # One transition at a time, each with python-canopen's own timeouts, tried twice
    # (a slow guest can miss one).
    for target in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"):
        for attempt in range(3):
            try:
                node.state = target
                break
            except RuntimeError as e:
                if attempt == 2:
                    check(f"node {n} to {target}", False, f"{e}; in {node.state}")
    check(f"node {n} OPERATION ENABLED by BaseNode402", node.state == "OPERATION ENABLED", node.state)


def main():
    args = sys.argv[1:]
    zlac = args[0] == "--zlac8015d"
    if zlac:
        args = args[1:]
    iface, drive_bin, eds, nodes = args[0], args[1], args[2], [int(n) for n in args[3:]]
    network = canopen.Network()
    network.connect(interface="socketcan", channel=iface)
    remotes = {}
    for n in nodes:
        node = canopen.BaseNode402(n, eds)
        network.add_node(node)
        remotes[n] = node
    booted = set()
    for n in nodes:
        network.subscribe(0x700 + n, lambda cob, data, ts: data == b"\x00" and booted.add(cob - 0x700))
    drive = subprocess.Popen([drive_bin, "--drive", "zlac8015d" if zlac else "cia402", "--can", iface,
                              "--nodes", ",".join(map(str, nodes)), "--velocity-time-constant-s", str(LAG_S)])
    try:
        for n, node in remotes.items():
            check(f"node {n} boot-up", until(lambda: n in booted, 10), sorted(booted))
            node.nmt.state = "PRE-OPERATIONAL"
            node.tpdo.read()
            node.rpdo.read()
            check(f"node {n} PDO mapping read (the EDS's default)",
                  node.rpdo[1].map[0].index == 0x6040 and node.rpdo[1].map[1].index == 0x60FF,
                  [(hex(v.index), v.subindex) for v in node.rpdo[1].map])
            tpdos = (1, 2, 3) if zlac else (1, 2)
            for t in tpdos:
                node.tpdo[t].trans_type = 255
                node.tpdo[t].event_timer = 20
                node.tpdo[t].save()
            node.setup_402_state_machine(read_pdos=True)
            check(f"node {n} TPDO event timers read back after python-canopen's PDO writes",
                  all(node.tpdo[t].event_timer == 20 and node.tpdo[t].enabled for t in tpdos),
                  [(node.tpdo[t].event_timer, node.tpdo[t].enabled, node.tpdo[t].trans_type) for t in tpdos])
            for t in tpdos:
                # python-canopen counts only SYNC types as periodic; the event timer's
                # period is told to it, so its state machine waits for each TPDO.
                node.tpdo[t].period = 0.02
            node.nmt.state = "OPERATIONAL"
            node.op_mode = "PROFILED VELOCITY"
            check(f"node {n} in profile velocity (0x6061)", node.sdo[0x6061].raw == 3, node.sdo[0x6061].raw)
            enable(node, n)

            rpdo = node.rpdo[1]
            if zlac:
                left, right = 120, -250
                rpdo[0].raw = 0x0F
                rpdo[1].raw = struct.unpack("<I", struct.pack("<hh", left, right))[0]
                rpdo.transmit()
                check(f"node {n} targets by RPDO 0x60FF:03, read back by SDO",
                      until(lambda: (node.sdo[0x60FF][1].raw, node.sdo[0x60FF][2].raw) == (left, right), 2),
                      (node.sdo[0x60FF][1].raw, node.sdo[0x60FF][2].raw))
                vel = node.tpdo[1]
                reached = until(lambda: abs(vel[0].raw - left) <= 1 and abs(vel[1].raw - right) <= 1, 2)
                check(f"node {n} both motors reach them in TPDO 0x606C:01/02 within the lag", reached,
                      (vel[0].raw, vel[1].raw))
                node.sdo[0x60FF][1].raw = -40
                node.sdo[0x60FF][2].raw = 75
                check(f"node {n} per-motor targets by SDO read back",
                      (node.sdo[0x60FF][1].raw, node.sdo[0x60FF][2].raw) == (-40, 75))
                reached = until(lambda: abs(vel[0].raw + 40) <= 1 and abs(vel[1].raw - 75) <= 1, 2)
                check(f"node {n} reached in TPDO", reached, (vel[0].raw, vel[1].raw))
            else:
                rpdo[0].raw = 0x0F
                rpdo[1].raw = 1500
                rpdo.transmit()
                check(f"node {n} target by RPDO read back by SDO", until(lambda: node.sdo[0x60FF].raw == 1500, 2),
                      node.sdo[0x60FF].raw)
                vel = node.tpdo[1]  # statusword, velocity actual
                check(f"node {n} reaches it in TPDO 0x606C within the lag",
                      until(lambda: abs(vel[1].raw - 1500) <= 1, 2), vel[1].raw)
                node.sdo[0x60FF].raw = -700
                check(f"node {n} target by SDO read back", node.sdo[0x60FF].raw == -700)
                check(f"node {n} reached in TPDO", until(lambda: abs(vel[1].raw + 700) <= 1, 2), vel[1].raw)

            node.emcy.reset()
            node.sdo[0x2FFF].raw = 1
            # The EMCY follows the SDO answer at once: it may be in before a wait() starts.
            seen = until(lambda: any(e.code == 0xFF00 for e in node.emcy.log), 3)
            check(f"node {n} EMCY of the fault", seen, [str(e) for e in node.emcy.log])
            check(f"node {n} FAULT in the statusword", until(lambda: node.state == "FAULT", 2), node.state)
            node.sdo[0x2FFF].raw = 0
            for _ in range(3):
                try:
                    node.reset_from_fault()
                except RuntimeError as e:  # python-canopen's 0.2 s TPDO wait, in a slow guest
                    print(f"retry: {e}", flush=True)
                if node.state == "OPERATION ENABLED":
                    break
            check(f"node {n} reset from FAULT: the fault cleared, OPERATION ENABLED again",
                  not node.is_faulted() and node.state == "OPERATION ENABLED", node.state)
        print(f"python-canopen BaseNode402 drove {len(remotes)} node(s) with {eds}", flush=True)
    finally:
        drive.terminate()
        drive.wait(timeout=10)
        network.disconnect()


if __name__ == "__main__":
    main()

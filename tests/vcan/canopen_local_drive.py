#!/usr/bin/env python3
"""python-canopen as the CiA 402 drives of can-bridge: one `canopen.LocalNode` per node,
built from the shipped EDS, on python-can's socketcan interface. python-canopen is the
SDO server, the NMT slave with its heartbeat producer (0x1017), the object dictionary
and the PDOs (the mapping can-bridge writes, read back with `PdoMap.read`); the CiA 402
state machine and a velocity loop are this file's, written from CiA 402, not from the
rig's emulation.

    canopen_local_drive.py IFACE EDS NODE [NODE ...]

The drive watches its master as CiA 301 and CiA 402 say: the heartbeat of the node that
0x1016:01 names (the master's node id in bits 16-23, the consumer time in ms in bits
0-15), monitored from the first one heard; silence past the consumer time is a
communication error: an EMCY 0x8130, then 0x6007's action (0 none, 1 fault, 2 disable
voltage, 3 quick stop).

Velocities are in counts/s (the EDS's unit; `velocity_unit = "counts/s"` in the bridge
config), positions in counts. Signals, for the test that drives it:
  SIGUSR1  node NODE[-1] raises an EMCY (0x2310, overcurrent) and enters FAULT; the
           fault's cause is gone at once, so a fault reset clears it;
  SIGUSR2  node NODE[-1]'s heartbeat stops, or starts again;
  SIGTERM  exit.
Prints a line for every state change, controlword, NMT state, EMCY and heartbeat
change, flushed, so the test can read what the drive saw.
"""
import signal
import sys
import threading
import time

import canopen

# Statuswords of the states (bits 0-3, 5, 6; CiA 402 table 30), and names.
SWITCH_ON_DISABLED = 0x0040
READY_TO_SWITCH_ON = 0x0021
SWITCHED_ON = 0x0023
OPERATION_ENABLED = 0x0027
QUICK_STOP_ACTIVE = 0x0007
FAULT = 0x0008
NAMES = {
    SWITCH_ON_DISABLED: "SWITCH ON DISABLED",
    READY_TO_SWITCH_ON: "READY TO SWITCH ON",
    SWITCHED_ON: "SWITCHED ON",
    OPERATION_ENABLED: "OPERATION ENABLED",
    QUICK_STOP_ACTIVE: "QUICK STOP ACTIVE",
    FAULT: "FAULT",
}
ACCEL_COUNTS_S2 = 4096 * 9 * 50.0  # the velocity ramp: 50 wheel turns/s² at gear 9
TICK_S = 0.002


def say(*parts):
    print(*parts, flush=True)


class Drive:
    """One axis: the CiA 402 state machine (controlword in, statusword out) and a
    velocity ramp, in the node's object dictionary."""

    def __init__(self, network, n, eds):
        self.n = n
        self.node = canopen.LocalNode(n, eds)
        network.add_node(self.node)
        self.lock = threading.Lock()
        self.state = SWITCH_ON_DISABLED
        self.controlword = 0
        self.mode = 0
        self.target = 0
        self.vel = 0.0
        self.pos = 0.0
        self.nmt = None
        self.tpdos = []
        self.next_tpdo = {}
        self.heartbeat_ms = 0
        self.network = network
        # The watch of the master: 0x1016:01's producer and time, when it was last
        # heard (None: not yet, or lost), 0x6007.
        self.consumer = (0, 0)
        self.master_heard = None
        self.abort_option = 1
        self.node.add_read_callback(self.on_read)
        self.node.add_write_callback(self.on_write)
        # Boot-up, then pre-operational (python-canopen starts the heartbeat at 0x1017).
        network.send_message(0x700 + n, [0])
        self.node.nmt.state = "PRE-OPERATIONAL"

    def on_read(self, index, subindex, od):
        with self.lock:
            if index == 0x6041:
                return self.state
            if index == 0x6061:
                return self.mode
            if index == 0x606C:
                return int(round(self.vel))
            if index == 0x6064:
                return int(round(self.pos))
            if index == 0x1001:
                return 1 if self.state == FAULT else 0
        return None

    def on_write(self, index, subindex, od, data):
        value = od.decode_raw(data)
        with self.lock:
            if index == 0x6040:
                self.on_controlword(value)
            elif index == 0x6060:
                self.mode = value
                say(f"node {self.n}: mode {value}")
            elif index == 0x60FF:
                self.target = value
            elif index == 0x1017:
                self.heartbeat_ms = value
            elif index == 0x1016 and subindex == 1:
                producer, ms = (value >> 16) & 0xFF, value & 0xFFFF
                if producer and producer != self.consumer[0]:
                    self.network.subscribe(0x700 + producer, self.on_master_heartbeat)
                self.consumer = (producer, ms)
                self.master_heard = None
                say(f"node {self.n}: heartbeat consumer of node {producer}, {ms} ms")
            elif index == 0x6007:
                self.abort_option = value
                say(f"node {self.n}: abort connection option {value}")

    def on_master_heartbeat(self, can_id, data, timestamp):
        with self.lock:
            if can_id == 0x700 + self.consumer[0] and len(data) == 1:
                self.master_heard = time.monotonic()

    def watch(self, now):
        """The heartbeat consumer: a communication error once per loss."""
        with self.lock:
            producer, ms = self.consumer
            if not ms or self.master_heard is None or now - self.master_heard <= ms / 1000.0:
                return
            silent_ms = (now - self.master_heard) * 1000.0
            self.master_heard = None
            say(f"node {self.n}: heartbeat of node {producer} lost ({silent_ms:.0f} ms): abort connection option {self.abort_option}")
            if self.abort_option == 1:
                self.go(FAULT)
            elif self.abort_option == 2:
                self.go(SWITCH_ON_DISABLED)
            elif self.abort_option == 3:
                if self.state == OPERATION_ENABLED:
                    self.go(QUICK_STOP_ACTIVE)
                elif self.state in (READY_TO_SWITCH_ON, SWITCHED_ON):
                    self.go(SWITCH_ON_DISABLED)
        self.node.emcy.send(0x8130, 0x11)
        say(f"node {self.n}: EMCY 0x8130")

    def on_controlword(self, cw):
        """CiA 402's transitions (figure 25): fault reset on bit 7 rising, then the
        device control commands by their masks."""
        prev, self.controlword = self.controlword, cw
        if cw != prev:
            say(f"node {self.n}: controlword 0x{cw:04X}")
        s = self.state
        if s == FAULT:
            if cw & 0x80 and not prev & 0x80:
                self.go(SWITCH_ON_DISABLED)
            return
        if cw & 0x82 == 0x00:  # disable voltage
            if s in (READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED, QUICK_STOP_ACTIVE):
                self.go(SWITCH_ON_DISABLED)
        elif cw & 0x86 == 0x02:  # quick stop
            if s == OPERATION_ENABLED:
                self.go(QUICK_STOP_ACTIVE)
            elif s in (READY_TO_SWITCH_ON, SWITCHED_ON):
                self.go(SWITCH_ON_DISABLED)
        elif cw & 0x87 == 0x06:  # shutdown
            if s in (SWITCH_ON_DISABLED, SWITCHED_ON, OPERATION_ENABLED):
                self.go(READY_TO_SWITCH_ON)
        elif cw & 0x8F == 0x07:  # switch on / disable operation
            if s in (READY_TO_SWITCH_ON, OPERATION_ENABLED):
                self.go(SWITCHED_ON)
        elif cw & 0x8F == 0x0F:  # enable operation
            if s == SWITCHED_ON:
                self.go(OPERATION_ENABLED)

    def go(self, state):
        if state != self.state:
            say(f"node {self.n}: {NAMES[self.state]} -> {NAMES[state]}")
            self.state = state

    def fault(self):
        with self.lock:
            self.go(FAULT)
        self.node.emcy.send(0x2310, 0x03)
        say(f"node {self.n}: EMCY 0x2310")

    def toggle_heartbeat(self):
        nmt = self.node.nmt
        if nmt._send_task is not None:
            nmt.stop_heartbeat()
            say(f"node {self.n}: heartbeat stopped")
        else:
            nmt.start_heartbeat(self.heartbeat_ms or 100)
            say(f"node {self.n}: heartbeat again")

    def on_rpdo(self, m):
        with self.lock:
            for var in m.map:
                if var.index == 0x60FF:
                    self.target = var.raw
            for var in m.map:
                if var.index == 0x6040:
                    self.on_controlword(var.raw)

    def tick(self, dt, now):
        nmt = self.node.nmt.state
        if nmt != self.nmt:
            say(f"node {self.n}: NMT {nmt}")
            self.nmt = nmt
            if nmt == "OPERATIONAL":
                # The mapping the master wrote, by python-canopen's own PDO code.
                self.node.rpdo.read(from_od=False)
                self.node.tpdo.read(from_od=False)
                for m in self.node.rpdo.map.values():
                    if m.enabled:
                        m.add_callback(self.on_rpdo)
                self.tpdos = [m for m in self.node.tpdo.map.values() if m.enabled and m.event_timer]
                say(f"node {self.n}: PDOs read, TPDOs " + ", ".join(f"0x{m.cob_id:03X}/{m.event_timer} ms" for m in self.tpdos))
        with self.lock:
            driving = self.state == OPERATION_ENABLED and self.mode in (3, 9)
            goal = float(self.target) if driving else 0.0
            step = ACCEL_COUNTS_S2 * dt
            self.vel += max(-step, min(step, goal - self.vel))
            self.pos += self.vel * dt
            values = {0x6041: self.state, 0x606C: int(round(self.vel)), 0x6064: int(round(self.pos))}
        if nmt != "OPERATIONAL":
            return
        for m in self.tpdos:
            due = self.next_tpdo.get(m.cob_id, 0.0)
            if now < due:
                continue
            self.next_tpdo[m.cob_id] = max(due + m.event_timer / 1000.0, now)
            for var in m.map:
                if var.index in values:
                    var.raw = values[var.index]
            m.transmit()


def main():
    iface, eds, *nodes = sys.argv[1:]
    network = canopen.Network()
    network.connect(interface="socketcan", channel=iface)
    drives = [Drive(network, int(n), eds) for n in nodes]
    # The handlers only raise flags: the loop acts on them (a handler runs between
    # the main thread's bytecodes, maybe while it holds a drive's lock).
    stop, emcy, heartbeat = threading.Event(), threading.Event(), threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: emcy.set())
    signal.signal(signal.SIGUSR2, lambda *_: heartbeat.set())
    say(f"python-canopen drives up: nodes {nodes} on {iface}")
    last = time.monotonic()
    while not stop.is_set():
        time.sleep(TICK_S)
        if emcy.is_set():
            emcy.clear()
            drives[-1].fault()
        if heartbeat.is_set():
            heartbeat.clear()
            drives[-1].toggle_heartbeat()
        now = time.monotonic()
        for d in drives:
            d.watch(now)
            d.tick(now - last, now)
        last = now
    for d in drives:
        d.node.nmt.stop_heartbeat()
    network.disconnect()
    say("python-canopen drives stopped")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""A CiA 402 velocity drive and a CiA 406 handle encoder on python `canopen`.

Usage: canopen_drive.py [--channel vcan0] [--drive-id 1] [--encoder-id 2] [--rate 1000]
                        [--motion sine:HZ:RAD] [--eds-dir tests/vcan/py-eds]
                        [--status FILE] [--ready-file FILE]

A third-party peer for `sea-driver` on vcan0, with none of the project's code: two
`canopen.LocalNode`s (their SDO server, NMT slave and heartbeat producer) over this
directory's own EDS files (standard CiA 301 / 402 / 406 objects only, no RPDO event
timer 0x1400:05, no manufacturer-specific object). Each node has a device name 0x1008
(VISIBLE_STRING, 49 bytes, from the EDS: "python canopen CiA 402 velocity drive (test
peer)" and "... CiA 406 linear encoder ..."), which the library's SDO server uploads
segmented, as the driver's bring-up reads it. What the library does not do, this file
does, the standard way:

- NMT: reset communication / reset node send the boot-up and enter pre-operational
  (reset communication restores 0x1000-0x1FFF to the EDS defaults, reset node every
  object); PDOs are exchanged only in operational.
- PDOs: on each SYNC, every valid TPDO (COB-ID bit 31 clear) whose transmission type
  N (1..240) divides the SYNC count is built from the mapping the master configured in
  this node's own 0x1A00.. (read back from the object dictionary after each change), and
  every RPDO received is decoded by its 0x1600 mapping and applied at the next SYNC.
  The PDO parameters are checked as CiA 301 says: the mapping can change only while
  the PDO is disabled and its count is 0, the COB-ID only while disabled, and a
  mapping must name mappable objects within 64 bits.
- The CiA 402 state machine on the controlword (shutdown 0x06, switch on 0x07, enable
  operation 0x0F, disable voltage, quick stop, fault reset on a rising bit 7) with the
  statusword of each state; mode 9 (cyclic synchronous velocity) only.
- The motor: in the powered states the velocity follows the target through the paper's
  velocity loop V(s) (second order, 12 Hz; a plain first-order lag is not what the
  shipped controllers were designed on, and the closed loop would be a different one),
  stepped exactly (zero-order hold) one period per SYNC; the position integrates.
  Quick stop and the fault reaction ramp the target to 0 at 0x6085 (rpm/s), then
  Quick stop active stays (0x605A 5-8) or goes to Switch on disabled (1-4), the fault
  reaction ends in Fault; without power the motor coasts down on friction (time
  constant 0.3 s). The motor steps on SYNC only: with no SYNC on the bus (a dead
  master) a ramp waits, the state changes are immediate.
- The encoder: a sine hand motion, one period per SYNC from the first SYNC on.
- The consumer heartbeat 0x1016:01 (master node id in bits 16-23, time in ms in bits
  0-15): armed by the first heartbeat of that node; when it is overdue the drive sends
  EMCY 0x8130 (error register: communication) and reacts as 0x6007 says (1 fault,
  2 disable voltage, 3 quick stop; default 1: the fault reaction ramps down at 0x6085,
  then Fault).

Test hooks: SIGUSR1 stops the drive's own heartbeat (its producer, 0x701), so that a
test can check what the master does when the drive goes silent; SIGUSR2 restarts it.
SIGINT/SIGTERM end the peer, which then prints one summary line (and writes it as JSON
to --status). --ready-file is written once both nodes are listening.
canopen_drive_test.py checks this peer against a python canopen master.
"""

import argparse
import json
import math
import os
import signal
import sys
import threading
import time
import types

# CiA 402 states and the statusword bits of each (bit 4 voltage enabled in the powered
# states, bit 9 remote: the drive follows the bus).
NOT_READY, SOD, RTSO, SO, OE, QSA, FRA, FAULT = (
    "not_ready_to_switch_on", "switch_on_disabled", "ready_to_switch_on", "switched_on",
    "operation_enabled", "quick_stop_active", "fault_reaction_active", "fault")
STATUSWORD = {NOT_READY: 0x0000, SOD: 0x0040, RTSO: 0x0021, SO: 0x0033, OE: 0x0037,
              QSA: 0x0017, FRA: 0x001F, FAULT: 0x0008}
REMOTE = 0x0200
TARGET_REACHED = 0x0400
POWERED = (OE, QSA, FRA)
# Quick stop option codes 0x605A that stay in Quick stop active at standstill (5-8);
# 1-4 go on to Switch on disabled. Every ramp here is the 0x6085 one (the current and
# voltage limits of 3, 4, 7, 8 are not modelled); 0 (no ramp) ramps as well.
STAY_IN_QUICK_STOP = (5, 6, 7, 8)

NMT_OPERATIONAL, NMT_PREOP = 5, 127
EMCY_HEARTBEAT = 0x8130     # life guard / heartbeat error (CiA 301)
EMCY_PDO_LENGTH = 0x8210    # PDO not processed due to length error
ERR_GENERIC, ERR_COMMUNICATION = 0x01, 0x10

ABORT_STATE = 0x08000022    # data cannot be transferred because of the present device state
ABORT_RANGE = 0x06090030    # value range of parameter exceeded
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042

# The paper's velocity loop V(s) = G1(s) (s + p) / Ks (eq. 15, the slow pole p of G1
# divided out), with its sign taken by the drive's direction: a drive tracks its target.
G1_NUM = (-0.1064, -279.4)
G1_DEN = (1.0, 81.64, 5821.0, 1389.0)
G1_SLOW_POLE = 0.2394
KS = 0.0484
COAST_S = 0.3


def velocity_loop():
    """V(s) = (n1 s + n0) / (s^2 + a s + b), DC gain ~1, from the paper's G1."""
    # Synthetic division of G1's denominator by (s + p).
    c2 = G1_DEN[1] - G1_SLOW_POLE
    c3 = G1_DEN[2] - G1_SLOW_POLE * c2
    n1, n0 = -G1_NUM[0] / KS, -G1_NUM[1] / KS
    return n1, n0, c2, c3


def zoh(dt):
    """Exact zero-order-hold step of the loop plus the position integrator.

    State [x1, x2, rev]: x1' = x2, x2' = -b x1 - a x2 + u (rpm), v = n0 x1 + n1 x2 (rpm),
    rev' = v / 60 (motor revolutions). Returns (Phi, Gamma, (n1, n0)) as lists: the
    exponential of the augmented matrix [[A, B], [0, 0]] dt, by scaling and squaring
    of its Taylor series (4x4, once at start; plain python, no numpy needed).
    """
    n1, n0, a, b = velocity_loop()
    m = [[0.0] * 4 for _ in range(4)]
    m[0][1] = 1.0
    m[1][0], m[1][1], m[1][3] = -b, -a, 1.0
    m[2][0], m[2][1] = n0 / 60.0, n1 / 60.0
    m = [[v * dt for v in row] for row in m]

    def mul(p, q):
        return [[sum(p[i][k] * q[k][j] for k in range(4)) for j in range(4)] for i in range(4)]

    norm = max(sum(abs(v) for v in row) for row in m)
    s = max(0, int(math.ceil(math.log2(max(norm, 1e-9)))) + 4)
    ms = [[v / 2.0**s for v in row] for row in m]
    eye = [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]
    e, term = [r[:] for r in eye], [r[:] for r in eye]
    for k in range(1, 20):
        term = [[v / k for v in row] for row in mul(term, ms)]
        e = [[e[i][j] + term[i][j] for j in range(4)] for i in range(4)]
    for _ in range(s):
        e = mul(e, e)
    return [row[:3] for row in e[:3]], [row[3] for row in e[:3]], (n1, n0)


class Peer:
    """The two nodes, their process data and the motor; every handler runs on
    python-can's notifier thread except the heartbeat watchdog, hence the lock."""

    def __init__(self, a, canopen):
        self.a = a
        self.canopen = canopen
        self.lock = threading.RLock()
        self.network = canopen.Network()
        self.drive = canopen.LocalNode(a.drive_id, os.path.join(a.eds_dir, "py-drive.eds"))
        self.encoder = canopen.LocalNode(a.encoder_id, os.path.join(a.eds_dir, "py-encoder.eds"))
        self.nodes = (self.drive, self.encoder)
        self.dt = 1.0 / a.rate
        self.phi, self.gamma, (self.n1, self.n0) = zoh(self.dt)
        self.motion_hz, self.motion_rad = a.motion
        self.x = [0.0, 0.0, 0.0]
        self.velocity_rpm = 0.0
        self.command_rpm = 0.0
        self.state = SOD
        self.fault_reason = None
        self.controlword = 0
        self.prev_controlword = 0
        self.target_rpm = 0
        self.pending = {}          # (index, sub) -> value from the RPDO since the last SYNC
        self.mode = 0
        self.syncs = 0
        self.rpdos = 0
        self.tpdos = 0
        self.emcys = []
        self.transitions = []      # (sync, from, to, controlword or cause)
        self.pdo_cache = {}        # node id -> parsed PDO parameters, None when stale
        self.hb_last = None        # wall clock of the master's last heartbeat
        self.hb_tripped = False
        self.running = True
        for node in self.nodes:
            node.add_read_callback(self.on_read)
            node.add_write_callback(self.make_on_write(node))

    # --- object dictionary -------------------------------------------------------------

    def value(self, node, index, sub=0):
        """An object's current value as the SDO server would upload it."""
        obj = node._find_object(index, sub)
        return obj.decode_raw(node.get_data(index, sub))

    def on_read(self, index, subindex, od):
        """Live values of the drive and the encoder (read callbacks of both nodes)."""
        # Each index exists in one of the two dictionaries only.
        if od.index == 0x6041:
            return self.statusword()
        if od.index == 0x6061:
            return self.mode
        if od.index == 0x6064:
            return self.position_inc()
        if od.index == 0x606C:
            return int(round(self.velocity_rpm))
        if od.index == 0x6004:
            return self.handle_um()
        return None

    def make_on_write(self, node):
        def on_write(index, subindex, od, data):
            with self.lock:
                self.check_write(node, index, subindex, od, data)
        return on_write

    def check_write(self, node, index, sub, od, data):
        """CiA 301 / 402 rules of a write, before the SDO server stores it."""
        value = od.decode_raw(data)
        if 0x1400 <= index <= 0x1BFF:
            self.check_pdo_write(node, index, sub, value)
            self.pdo_cache[node.id] = None
        elif node is self.drive and index == 0x6060:
            if value != 9:
                raise self.canopen.SdoAbortedError(ABORT_RANGE)
            self.mode = 9
        elif node is self.drive and index in (0x6040, 0x60FF):
            self.pending[(index, 0)] = value
        elif node is self.drive and index == 0x6007 and value not in (0, 1, 2, 3):
            raise self.canopen.SdoAbortedError(ABORT_RANGE)
        elif node is self.drive and index == 0x605A and not 0 <= value <= 8:
            raise self.canopen.SdoAbortedError(ABORT_RANGE)
        elif node is self.drive and index == 0x1016:
            self.hb_last, self.hb_tripped = None, False

    def check_pdo_write(self, node, index, sub, value):
        abort = self.canopen.SdoAbortedError
        if 0x1400 <= index < 0x1600 or 0x1800 <= index < 0x1A00:  # communication parameter
            if sub == 1:
                old = self.value(node, index, 1)
                # The COB-ID (bits 0-29) may change only while the PDO is disabled.
                if not old & 0x80000000 and not value & 0x80000000 and value & 0x3FFFFFFF != old & 0x3FFFFFFF:
                    raise abort(ABORT_RANGE)
                if value & 0x20000000:  # 29-bit ids: not on this node
                    raise abort(ABORT_RANGE)
            elif sub == 2:
                # Synchronous only: 1..240 (every N SYNCs); the acyclic and event-driven
                # types are not implemented, and are refused rather than ignored.
                if not 1 <= value <= 240:
                    raise abort(ABORT_RANGE)
            return
        comm_index = index - 0x200
        cob = self.value(node, comm_index, 1)
        if sub == 0:
            if value > 8:
                raise abort(ABORT_RANGE)
            if not cob & 0x80000000 and value != 0:
                raise abort(ABORT_STATE)
            bits = 0
            for i in range(1, value + 1):
                bits += self.check_mappable(node, self.value(node, index, i), index)
            if bits > 64:
                raise abort(ABORT_PDO_LENGTH)
        else:
            if self.value(node, index, 0) != 0 or not cob & 0x80000000:
                raise abort(ABORT_STATE)
            if value != 0:
                self.check_mappable(node, value, index)

    def check_mappable(self, node, entry, map_index):
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        try:
            obj = node._find_object(index, sub)
        except self.canopen.SdoAbortedError:
            raise self.canopen.SdoAbortedError(ABORT_NOT_MAPPABLE)
        rpdo = map_index < 0x1A00
        ok = obj.pdo_mappable and len(obj) == bits and (obj.writable if rpdo else obj.readable)
        if not ok:
            raise self.canopen.SdoAbortedError(ABORT_NOT_MAPPABLE)
        return bits

    def pdos(self, node):
        """The node's PDOs as its object dictionary holds them now:
        ([(cob, type, [(index, sub, bits)])] for TPDOs, same for RPDOs)."""
        cached = self.pdo_cache.get(node.id)
        if cached is not None:
            return cached
        tpdos, rpdos = [], []
        for base, out in ((0x1800, tpdos), (0x1400, rpdos)):
            for n in range(4):
                comm = base + n
                if comm not in node.object_dictionary:
                    continue
                cob = self.value(node, comm, 1)
                if cob & 0x80000000:
                    continue
                kind = self.value(node, comm, 2)
                entries = []
                for i in range(1, self.value(node, comm + 0x200, 0) + 1):
                    e = self.value(node, comm + 0x200, i)
                    entries.append((e >> 16, (e >> 8) & 0xFF, e & 0xFF))
                out.append((cob & 0x7FF, kind, entries))
        self.pdo_cache[node.id] = (tpdos, rpdos)
        return tpdos, rpdos

    # --- process values ----------------------------------------------------------------

    def statusword(self):
        sw = STATUSWORD[self.state] | REMOTE
        standstill = abs(self.velocity_rpm) < 1.0 and abs(self.command_rpm) < 1.0
        if (self.state == QSA and standstill) or (self.state == OE and abs(self.velocity_rpm - self.target_rpm) < 10.0):
            sw |= TARGET_REACHED
        return sw

    def position_inc(self):
        return int(round(self.x[2] * self.a.increments_per_rev))

    def handle_um(self):
        t = self.syncs * self.dt
        phi = self.motion_rad * math.sin(2.0 * math.pi * self.motion_hz * t)
        return int(round(phi * self.a.winch_radius_m * 1e6))

    def pdo_value(self, node, index, sub):
        if node is self.drive and index == 0x6041:
            return self.statusword()
        if node is self.drive and index == 0x6064:
            return self.position_inc()
        if node is self.drive and index == 0x606C:
            return int(round(self.velocity_rpm))
        if node is self.encoder and index == 0x6004:
            return self.handle_um()
        return self.value(node, index, sub)

    # --- CiA 402 ---------------------------------------------------------------------

    def go(self, new, why):
        if new != self.state:
            self.transitions.append((self.syncs, self.state, new, why))
            print(f"canopen-drive: sync {self.syncs}: {self.state} -> {new} ({why})", flush=True)
            self.state = new

    def apply_controlword(self, cw):
        prev, self.prev_controlword = self.prev_controlword, cw
        s = self.state
        why = f"controlword {cw:#06x}"
        if s in (FRA,):
            return
        if s == FAULT:
            if cw & 0x80 and not prev & 0x80:
                self.fault_reason = None
                self.drive.data_store.setdefault(0x1001, {})[0] = b"\x00"
                self.drive.emcy.reset()
                self.go(SOD, why + ": fault reset")
            return
        if cw & 0x80:
            return
        if cw & 0x02 == 0:                      # disable voltage
            self.go(SOD, why)
        elif cw & 0x06 == 0x02:                 # quick stop
            if s == OE:
                self.go(QSA, why)
            elif s in (RTSO, SO):
                self.go(SOD, why)
        elif cw & 0x0F == 0x06:                 # shutdown
            if s in (SOD, SO, OE):
                self.go(RTSO, why)
        elif cw & 0x0F == 0x07:                 # switch on (and disable operation)
            if s == RTSO or s == OE:
                self.go(SO, why)
        elif cw & 0x0F == 0x0F:                 # enable operation
            if s in (SO, RTSO):
                if self.mode != 9:
                    return  # no mode of operation set: stays
                self.go(OE, why)
            elif s == QSA and self.value(self.drive, 0x605A) in STAY_IN_QUICK_STOP:
                self.go(OE, why)

    def fault(self, why, register):
        self.fault_reason = why
        self.drive.data_store.setdefault(0x1001, {})[0] = bytes([register | ERR_GENERIC])
        if self.state in POWERED:
            self.go(FRA, why)
        else:
            self.go(FAULT, why)

    def emcy(self, node, code, register):
        self.emcys.append((node.id, code))
        node.emcy.send(code, register)
        print(f"canopen-drive: node {node.id}: EMCY {code:#06x}", flush=True)

    # --- the SYNC --------------------------------------------------------------------

    def step(self):
        """The motor over the period that just ended, with the command held over it."""
        if self.state in POWERED:
            u = self.command_rpm
            x = self.x
            self.x = [sum(self.phi[i][j] * x[j] for j in range(3)) + self.gamma[i] * u for i in range(3)]
            self.velocity_rpm = self.n0 * self.x[0] + self.n1 * self.x[1]
        else:
            v0 = self.velocity_rpm
            k = math.exp(-self.dt / COAST_S)
            self.velocity_rpm = v0 * k
            self.x[2] += v0 * COAST_S * (1.0 - k) / 60.0
            self.x[0], self.x[1] = self.velocity_rpm / self.n0, 0.0

    def set_command(self):
        """The command for the next period, from the state and the latched target."""
        if self.state == OE:
            self.command_rpm = float(self.target_rpm)
        elif self.state in (QSA, FRA):
            dec = max(self.value(self.drive, 0x6085), 1) * self.dt
            c = self.command_rpm
            self.command_rpm = 0.0 if abs(c) <= dec else c - math.copysign(dec, c)
            if self.command_rpm == 0.0 and abs(self.velocity_rpm) < 1.0:
                if self.state == FRA:
                    self.go(FAULT, "fault reaction ended at standstill")
                elif self.value(self.drive, 0x605A) not in STAY_IN_QUICK_STOP:
                    self.go(SOD, "quick stop ended at standstill (0x605A 1-4)")
        else:
            self.command_rpm = 0.0

    def on_sync(self):
        self.syncs += 1
        self.step()
        if self.drive.nmt._state == NMT_OPERATIONAL:
            # Latch the RPDO received since the previous SYNC.
            p, self.pending = self.pending, {}
            if (0x60FF, 0) in p:
                self.target_rpm = p[(0x60FF, 0)]
            if (0x6040, 0) in p:
                self.controlword = p[(0x6040, 0)]
                self.apply_controlword(self.controlword)
        self.set_command()
        for node in self.nodes:
            if node.nmt._state != NMT_OPERATIONAL:
                continue
            for cob, kind, entries in self.pdos(node)[0]:
                if self.syncs % kind:
                    continue
                payload, bits = 0, 0
                for index, sub, n in entries:
                    payload |= (self.pdo_value(node, index, sub) & ((1 << n) - 1)) << bits
                    bits += n
                self.network.send_message(cob, payload.to_bytes((bits + 7) // 8, "little"))
                self.tpdos += 1

    def on_rpdo(self, cob, data):
        if self.drive.nmt._state != NMT_OPERATIONAL:
            return
        for rcob, _kind, entries in self.pdos(self.drive)[1]:
            if rcob != cob:
                continue
            bits = sum(n for _, _, n in entries)
            if len(data) * 8 < bits:
                self.emcy(self.drive, EMCY_PDO_LENGTH, ERR_COMMUNICATION)
                return
            raw, at = int.from_bytes(data, "little"), 0
            for index, sub, n in entries:
                obj = self.drive._find_object(index, sub)
                v = (raw >> at) & ((1 << n) - 1)
                at += n
                self.pending[(index, sub)] = obj.decode_raw(v.to_bytes(n // 8, "little"))
            self.rpdos += 1

    # --- NMT and heartbeat -----------------------------------------------------------

    def on_nmt(self, can_id, data, timestamp):
        cmd, target = data[0], data[1]
        with self.lock:
            for node in self.nodes:
                if target not in (0, node.id) or cmd not in (0x81, 0x82):
                    continue
                # Reset node restores every object, reset communication 0x1000-0x1FFF.
                for index in list(node.data_store):
                    if cmd == 0x81 or 0x1000 <= index <= 0x1FFF:
                        del node.data_store[index]
                self.pdo_cache[node.id] = None
                if node is self.drive:
                    self.hb_last, self.hb_tripped = None, False
                    if cmd == 0x81:
                        self.mode, self.pending = 0, {}
                        self.go(SOD, "NMT reset node")
                node.nmt.stop_heartbeat()
                node.nmt.send_command(cmd)       # state 0: sends the boot-up
                node.nmt.send_command(0x80)      # then pre-operational (heartbeat from 0x1017)

    def consumer(self):
        """(master node id, ms) of 0x1016:01, or None when off."""
        v = self.value(self.drive, 0x1016, 1)
        node, ms = (v >> 16) & 0x7F, v & 0xFFFF
        return (node, ms) if node and ms else None

    def watch_heartbeat(self):
        while self.running:
            time.sleep(0.005)
            with self.lock:
                c = self.consumer()
                if c is None or self.hb_last is None or self.hb_tripped:
                    continue
                if time.monotonic() - self.hb_last > c[1] / 1000.0:
                    self.hb_tripped = True
                    self.emcy(self.drive, EMCY_HEARTBEAT, ERR_COMMUNICATION | ERR_GENERIC)
                    why = f"heartbeat of node {c[0]} overdue ({c[1]} ms)"
                    option = self.value(self.drive, 0x6007)
                    if option == 1:
                        self.fault(why, ERR_COMMUNICATION)
                    elif option == 2:
                        self.go(SOD, why + ": disable voltage (0x6007 = 2)")
                    elif option == 3 and self.state == OE:
                        self.go(QSA, why + ": quick stop (0x6007 = 3)")

    def on_message(self, msg):
        """Every frame on the bus (a python-can listener on the notifier thread)."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        cob = msg.arbitration_id
        with self.lock:
            if cob == self.a.sync_cob_id:
                self.on_sync()
            elif 0x701 <= cob <= 0x77F:
                c = self.consumer()
                if c is not None and cob == 0x700 + c[0]:
                    self.hb_last = time.monotonic()
            elif 0x180 < cob < 0x580:
                self.on_rpdo(cob, bytes(msg.data))

    # --- run -------------------------------------------------------------------------

    def summary(self):
        return {
            "syncs": self.syncs, "rpdos": self.rpdos, "tpdos": self.tpdos,
            "state": self.state, "statusword": self.statusword(), "fault": self.fault_reason,
            "emcys": [f"{n}:{c:#06x}" for n, c in self.emcys],
            "transitions": [f"{s}:{a}->{b}" for s, a, b, _ in self.transitions],
            "pdo_mapping": {str(n.id): {"tpdo": [[hex(c), k, [f"{i:04x}:{s}:{b}" for i, s, b in e]] for c, k, e in self.pdos(n)[0]],
                                        "rpdo": [[hex(c), k, [f"{i:04x}:{s}:{b}" for i, s, b in e]] for c, k, e in self.pdos(n)[1]]}
                            for n in self.nodes},
        }


def start(a, interface, channel):
    """A Peer with options `a` on a python-can bus, powered on: both nodes boot up and
    are pre-operational, the heartbeat watchdog runs."""
    import can
    import canopen
    peer = Peer(a, canopen)

    class Listener(can.Listener):
        def on_message_received(self, msg):
            peer.on_message(msg)

    peer.network.listeners.append(Listener())
    peer.network.connect(interface=interface, channel=channel)
    # The heartbeat producers are canopen's (NmtSlave, on python-can's send_periodic);
    # python-can's socketcan bus does that through the kernel's CAN_BCM sockets, which
    # the test guest's kernel lacks: use python-can's own thread-based cyclic task.
    peer.network.bus._send_periodic_internal = types.MethodType(
        can.BusABC._send_periodic_internal, peer.network.bus)
    for node in peer.nodes:
        peer.network.add_node(node)
    # NMT after the LocalNodes' own handler (which only records the state).
    peer.network.subscribe(0, peer.on_nmt)
    threading.Thread(target=peer.watch_heartbeat, daemon=True).start()
    # Power-on: boot-up, then pre-operational, as after a reset.
    peer.on_nmt(0, bytes([0x81, 0]), None)
    return peer


def options(argv=None):
    """The command line (also the defaults a test builds a Peer from)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--drive-id", type=int, default=1)
    ap.add_argument("--encoder-id", type=int, default=2)
    ap.add_argument("--rate", type=float, default=1000.0, help="Hz: the motor advances 1/rate per SYNC")
    ap.add_argument("--sync-cob-id", type=lambda s: int(s, 0), default=0x080)
    ap.add_argument("--increments-per-rev", type=float, default=2000.0)
    ap.add_argument("--winch-radius-m", type=float, default=0.00725)
    ap.add_argument("--motion", type=parse_motion, default=(0.5, 0.3), help="sine:HZ:RAD (hand angle)")
    ap.add_argument("--eds-dir", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "py-eds"))
    ap.add_argument("--status", help="write the summary as JSON here at the end")
    ap.add_argument("--ready-file", help="write this file once both nodes listen")
    a = ap.parse_args(argv)
    for name in ("drive_id", "encoder_id"):
        if not 1 <= getattr(a, name) <= 127:
            ap.error(f"--{name.replace('_', '-')} must be a node id 1..127")
    if a.drive_id == a.encoder_id:
        ap.error("--drive-id and --encoder-id must differ")
    if not (math.isfinite(a.rate) and a.rate > 0):
        ap.error("--rate must be a positive number of Hz")
    return a


def parse_motion(text):
    try:
        kind, hz, rad = text.split(":")
        if kind != "sine":
            raise ValueError
        hz, rad = float(hz), float(rad)
        if not (math.isfinite(hz) and math.isfinite(rad) and hz >= 0):
            raise ValueError
        return hz, rad
    except ValueError:
        raise argparse.ArgumentTypeError(f"--motion {text!r}: want sine:HZ:RAD, e.g. sine:0.5:0.3")


def main():
    a = options()
    try:
        import can
        import canopen
    except ImportError as e:
        print(f"canopen-drive: error: {e} (install with `python3 -m pip install canopen python-can`)", file=sys.stderr)
        return 2

    peer = start(a, "socketcan", a.channel)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())

    def heartbeat(on):
        with peer.lock:
            if on:
                peer.drive.nmt.start_heartbeat(peer.value(peer.drive, 0x1017))
            else:
                peer.drive.nmt.stop_heartbeat()
        print(f"canopen-drive: drive heartbeat {'on' if on else 'off'} (signal)", flush=True)

    signal.signal(signal.SIGUSR1, lambda *_: heartbeat(False))
    signal.signal(signal.SIGUSR2, lambda *_: heartbeat(True))
    try:
        print(f"canopen-drive: drive node {a.drive_id}, encoder node {a.encoder_id} on {a.channel} "
              f"(python canopen {canopen.__version__}), listening", flush=True)
        if a.ready_file:
            with open(a.ready_file, "w") as f:
                f.write("ready\n")
        while not stop.wait(0.1):
            pass
    finally:
        peer.running = False
        for node in peer.nodes:
            node.nmt.stop_heartbeat()
        peer.network.disconnect()
    s = peer.summary()
    print("canopen-drive: summary " + json.dumps(s), flush=True)
    if a.status:
        with open(a.status, "w") as f:
            json.dump(s, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())

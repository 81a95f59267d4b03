#!/usr/bin/env python3
"""The driver's control cycle written with python-can, as a user might: the peer of the
driver-loop benchmark (bench/run-loop).

Usage:
  loop_peer_python.py virtual   --matrices M.json [--cycles N]
  loop_peer_python.py socketcan --matrices M.json [--cycles N] [--channel vcan0]

Each cycle, as sea-driver's loop does it: send SYNC (0x080, no data); wait for the three
TPDOs (0x181: statusword u16 + position i32, motor increments; 0x281: velocity i32, rpm;
0x182: handle position i32, um); tau_h = Ks (phi_m - phi_h), tau_d = -Zd Ks phi_h,
e = tau_d - tau_h; the controller's state-space update u = C x + D [tau_h; e],
x' = A x + B [tau_h; e] (numpy, the matrices the Rust loop runs, dumped by the
`controller_matrices` example into M.json with the rig's scalings); saturate at
omega_max; send RPDO1 0x201 (controlword 0x000F + target velocity i32, rpm). No pacing:
the next SYNC goes out as soon as the RPDO is sent (like `--lockstep --unpaced`).

- `virtual`: python-can's in-process virtual bus; a responder thread plays the drive and
  the encoder (answers each SYNC with the three TPDOs from a small model: CiA 402 states
  by controlword, motor position integrating the commanded velocity, handle on a 1 Hz
  sine of 0.5 rad).
- `socketcan`: a real bus (vcan0) with the `vcan-sim` binary running on it; start-up as
  the driver does it (NMT reset communication, the two boot-ups, SDO writes of 0x1017 =
  100 ms on both nodes, 0x6060 = 9 and, where the simulator has it, the RPDO timeout
  0x2000 = 5000 ms as the driver writes it in lockstep; NMT start), then the controlword sequence 0x06,
  0x07, 0x0F over SYNC cycles until Operation enabled; at the end quick stop and disable
  voltage.

Prints one JSON line: cycles, wall time of the measured cycles, cycles/s, us per cycle,
and the loop's own work per cycle (last TPDO in to RPDO sent) p50/p99 in us.
"""

import argparse
import json
import struct
import sys
import threading
import time

import can
import numpy as np

SYNC, TPDO1, TPDO2, ENC, RPDO1 = 0x080, 0x181, 0x281, 0x182, 0x201
CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE, CW_QUICK_STOP, CW_DISABLE = 0x06, 0x07, 0x0F, 0x02, 0x00


def state_of(sw):
    """CiA 402 state name from the statusword (the standard masks)."""
    if sw & 0x4F == 0x40:
        return "switch on disabled"
    if sw & 0x6F == 0x21:
        return "ready to switch on"
    if sw & 0x6F == 0x23:
        return "switched on"
    if sw & 0x6F == 0x27:
        return "operation enabled"
    if sw & 0x6F == 0x07:
        return "quick stop active"
    if sw & 0x4F in (0x08, 0x0F):
        return "fault"
    return "not ready"


NEXT_CW = {
    "switch on disabled": CW_SHUTDOWN,
    "ready to switch on": CW_SWITCH_ON,
    "switched on": CW_ENABLE,
    "operation enabled": CW_ENABLE,
}


class Law:
    """x' = A x + B v, u = C x + D v with v = [tau_h, e]."""

    def __init__(self, m):
        self.a = np.array(m["a"], dtype=float)
        self.b = np.array(m["b"], dtype=float)
        self.c = np.array(m["c"], dtype=float)[0]
        self.d = np.array(m["d"], dtype=float)[0]
        self.x = np.zeros(self.a.shape[0])

    def step(self, y, e):
        v = np.array((y, e))
        u = float(self.c @ self.x + self.d @ v)
        self.x = self.a @ self.x + self.b @ v
        return u


def responder(bus, stop, rate_hz, scal):
    """The drive and the encoder on the virtual bus: TPDOs on each SYNC."""
    sw, cw, target_rpm, pos_inc, k = 0x40, 0, 0, 0.0, 0
    dt = 1.0 / rate_hz
    inc_per_rpm_s = scal["increments_per_rev"] / 60.0
    pack_t1, pack_i32 = struct.Struct("<Hi").pack, struct.Struct("<i").pack
    while not stop.is_set():
        m = bus.recv(0.1)
        if m is None:
            continue
        if m.arbitration_id == RPDO1:
            cw, target_rpm = struct.unpack_from("<Hi", m.data)
            sw = {CW_SHUTDOWN: 0x21, CW_SWITCH_ON: 0x23, CW_ENABLE: 0x27, CW_QUICK_STOP: 0x07}.get(cw, 0x40)
        elif m.arbitration_id == SYNC:
            k += 1
            pos_inc += target_rpm * inc_per_rpm_s * dt
            x_um = round(0.5 * np.sin(2 * np.pi * k * dt) * scal["winch_radius_m"] * 1e6)
            bus.send(can.Message(arbitration_id=TPDO1, data=pack_t1(sw, round(pos_inc)), is_extended_id=False))
            bus.send(can.Message(arbitration_id=TPDO2, data=pack_i32(round(target_rpm)), is_extended_id=False))
            bus.send(can.Message(arbitration_id=ENC, data=pack_i32(x_um), is_extended_id=False))


def wait_for(bus, pred, timeout, what):
    end = time.monotonic() + timeout
    while True:
        left = end - time.monotonic()
        if left <= 0:
            sys.exit(f"loop_peer_python: no {what} within {timeout} s")
        m = bus.recv(left)
        if m is not None and pred(m):
            return m


def sdo_write(bus, node, index, sub, value, size, timeout, optional=False):
    cmd = {1: 0x2F, 2: 0x2B, 4: 0x23}[size]
    data = struct.pack("<BHB", cmd, index, sub) + value.to_bytes(size, "little") + bytes(4 - size)
    bus.send(can.Message(arbitration_id=0x600 + node, data=data, is_extended_id=False))
    r = wait_for(bus, lambda m: m.arbitration_id == 0x580 + node, timeout, f"SDO answer of node {node}")
    if r.data[0] != 0x60:
        code = struct.unpack_from("<I", r.data, 4)[0]
        if optional:
            return False
        sys.exit(f"loop_peer_python: SDO write {index:#06x}:{sub} on node {node} aborted: {code:#010x}")


def start_up(bus, drive, encoder, timeout):
    """NMT reset communication, boot-ups, heartbeat and mode by SDO, NMT start."""
    bus.send(can.Message(arbitration_id=0x000, data=[0x82, 0], is_extended_id=False))
    booted = set()
    while booted != {drive, encoder}:
        m = wait_for(bus, lambda m: m.arbitration_id in (0x700 + drive, 0x700 + encoder) and m.data[:1] == b"\x00", timeout, "boot-up")
        booted.add(m.arbitration_id - 0x700)
    for node in (drive, encoder):
        sdo_write(bus, node, 0x1017, 0, 100, 2, timeout)
    sdo_write(bus, drive, 0x6060, 0, 9, 1, timeout)
    # The drive's RPDO timeout (0x2000:00, a watchdog of newer vcan-sim builds), set as
    # sea-driver sets it in lockstep (5000 ms); an older simulator without it aborts.
    sdo_write(bus, drive, 0x2000, 0, 5000, 2, timeout, optional=True)
    bus.send(can.Message(arbitration_id=0x000, data=[0x01, 0], is_extended_id=False))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bus", choices=["virtual", "socketcan"])
    ap.add_argument("--matrices", required=True)
    ap.add_argument("--cycles", type=int, default=10000)
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--timeout", type=float, default=10.0, help="s per answer (start-up, TPDOs)")
    a = ap.parse_args()
    with open(a.matrices) as f:
        m = json.load(f)
    scal = m["rig"]
    ks, zd = scal["ks_nm_per_rad"], m["zd_ratio"]
    omega_max = scal["omega_max_rad_s"]
    drive, encoder = scal["drive_id"], scal["encoder_id"]
    rad_per_um = 1e-6 / scal["winch_radius_m"]
    rad_per_inc = scal["direction"] * 2 * np.pi / (scal["increments_per_rev"] * scal["gear_ratio"])
    rpm_per_rad_s = -scal["direction"] * scal["gear_ratio"] * 60.0 / (2 * np.pi)
    law = Law(m)

    stop = threading.Event()
    peer = None
    if a.bus == "virtual":
        bus = can.Bus(interface="virtual", channel="sea-bench")
        rbus = can.Bus(interface="virtual", channel="sea-bench")
        peer = threading.Thread(target=responder, args=(rbus, stop, m["rate_hz"], scal), daemon=True)
        peer.start()
    else:
        bus = can.Bus(interface="socketcan", channel=a.channel)
        start_up(bus, drive, encoder, a.timeout)

    sync = can.Message(arbitration_id=SYNC, data=b"", is_extended_id=False)
    pack_rpdo = struct.Struct("<Hi").pack
    t1 = struct.Struct("<Hi").unpack_from
    i32 = struct.Struct("<i").unpack_from
    wanted = {TPDO1, TPDO2, ENC}

    def exchange(controlword_of):
        """One cycle; controlword_of(statusword, phi_h, phi_m) -> (controlword, omega_d)."""
        bus.send(sync)
        got = set()
        sw = pos_inc = pos_um = 0
        end = time.monotonic() + a.timeout
        while got != wanted:
            msg = bus.recv(end - time.monotonic())
            if msg is None:
                sys.exit(f"loop_peer_python: TPDOs missing after {a.timeout} s (got {sorted(got)})")
            i = msg.arbitration_id
            if i == TPDO1:
                sw, pos_inc = t1(msg.data)
            elif i == TPDO2:
                pass  # velocity actual value: recorded by the driver, unused by the law
            elif i == ENC:
                (pos_um,) = i32(msg.data)
            else:
                continue
            got.add(i)
        t_in = time.perf_counter()
        cw, omega_d = controlword_of(sw, pos_um * rad_per_um, pos_inc * rad_per_inc)
        bus.send(can.Message(arbitration_id=RPDO1, data=pack_rpdo(cw, round(omega_d * rpm_per_rad_s)), is_extended_id=False))
        return sw, time.perf_counter() - t_in

    # Enable: controlword sequence over SYNC cycles, command 0.
    state = "?"
    for _ in range(500):
        sw, _ = exchange(lambda sw, *_: (NEXT_CW.get(state_of(sw), CW_DISABLE), 0.0))
        state = state_of(sw)
        if state == "operation enabled":
            break
    else:
        sys.exit(f"loop_peer_python: the drive did not reach operation enabled (in {state})")

    def control(sw, phi_h, phi_m):
        tau_h = ks * (phi_m - phi_h)
        tau_d = -zd * ks * phi_h
        u = law.step(tau_h, tau_d - tau_h)
        return CW_ENABLE, min(max(u, -omega_max), omega_max)

    compute = [0.0] * a.cycles
    t0 = time.perf_counter()
    for k in range(a.cycles):
        _, compute[k] = exchange(control)
    wall = time.perf_counter() - t0

    for cw in (CW_QUICK_STOP, CW_DISABLE, CW_DISABLE):
        exchange(lambda *_: (cw, 0.0))
    stop.set()
    if peer is not None:
        peer.join()
        rbus.shutdown()
    bus.shutdown()
    compute.sort()
    pct = lambda p: 1e6 * compute[min(len(compute) - 1, int(p * len(compute)))]
    print(json.dumps({
        "bus": a.bus, "cycles": a.cycles, "wall_s": round(wall, 6),
        "cycles_per_s": round(a.cycles / wall, 1), "us_per_cycle": round(1e6 * wall / a.cycles, 3),
        "compute_us_p50": round(pct(0.5), 2), "compute_us_p99": round(pct(0.99), 2),
        "python": sys.version.split()[0], "python_can": can.__version__, "numpy": np.__version__,
    }))


if __name__ == "__main__":
    main()

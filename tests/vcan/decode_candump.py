#!/usr/bin/env python3
"""Independent decoder of a `candump -L` log of one sea-driver + vcan-sim run.

Usage: decode_candump.py BUS.log --summary RUN.json --record RUN.csv [--zd 0.6]
                         [--after-marker 7FF] [--end-marker 7FE]

Pure Python stdlib and deliberately none of the project's code: it re-derives from the
raw frames what the driver claims to have done (CANopen bring-up, CiA 402 sequencing,
the per-SYNC process data) and re-computes the rig quantities with the rig's published
scalings, so a bug shared by the driver and the simulator (same codec crate) still shows
up here. Every check prints a PASS/FAIL line; exit status 1 if any failed.
"""

import argparse
import csv
import json
import math
import re
import sys

# The paper's rig (README / driver/src/rig.rs defaults), written out again on purpose.
KS = 0.0484  # Nm/rad, cable stiffness
UM_PER_RAD_HANDLE = 0.00725 / 1e-6  # handle encoder: x_um * 1e-6 / 0.00725 = phi_h
INC_PER_REV = 2000  # motor encoder increments per motor revolution
GEAR = 14  # motor revolutions per winch revolution
DIRECTION = -1  # phi_m per positive motor turn

NMT, SYNC = 0x000, 0x080
DRIVE, ENCODER = 1, 2
TPDO1_DRIVE, TPDO2_DRIVE, TPDO1_ENC, RPDO1_DRIVE = 0x181, 0x281, 0x182, 0x201
MASTER_IDS = {NMT, SYNC, RPDO1_DRIVE, 0x600 + DRIVE, 0x600 + ENCODER}

failures = []


def check(ok, what):
    print(f"decode: {'PASS' if ok else 'FAIL'}: {what}")
    if not ok:
        failures.append(what)
    return ok


def parse_log(path, after_marker, end_marker):
    """Frames (can_id, bytes) of a candump -L log, between the start and end markers.

    Returns (frames in send order, drop_lines). A `-d` DROPCOUNT line means the kernel dropped frames
    before candump read them: the log is incomplete and every count below is wrong.
    """
    line_re = re.compile(r"^\((\d+)\.(\d+)\)\s+\S+\s+([0-9A-Fa-f]{3,8})#([0-9A-Fa-f]*)\s*$")
    frames, drops, started = [], [], after_marker is None
    with open(path) as f:
        for line in f:
            if "DROPCOUNT" in line or "dropped" in line.lower():
                drops.append(line.strip())
                continue
            m = line_re.match(line)
            if not m:
                continue
            stamp = (int(m.group(1)), int(m.group(2)))
            can_id, data = int(m.group(3), 16), bytes.fromhex(m.group(4))
            if not started or can_id == after_marker:  # the marker may have been resent
                started = started or can_id == after_marker
                continue
            if end_marker is not None and can_id == end_marker:
                break
            frames.append((stamp, can_id, data))
    # candump prints frames in the order its socket received them, which on a multi-CPU
    # kernel is not the order they were sent: vcan loops each frame back through the
    # sending CPU's backlog queue, so a reply queued on one CPU can overtake the request
    # still queued on another. The timestamp is taken when the frame is queued, in the
    # sender's context, so a stable sort by it restores the causal order.
    frames.sort(key=lambda f: f[0])
    return [(cid, d) for _, cid, d in frames], drops


def i32(b, off):
    return int.from_bytes(b[off : off + 4], "little", signed=True)


def u16(b, off):
    return int.from_bytes(b[off : off + 2], "little")


def phi_h(x_um):
    return x_um / UM_PER_RAD_HANDLE


def phi_m(inc):
    return DIRECTION * inc * 2 * math.pi / (INC_PER_REV * GEAR)


def find(frames, pred, start=0):
    """Index of the first frame at or after start matching pred, or None."""
    for i in range(start, len(frames)):
        if pred(*frames[i]):
            return i
    return None


def check_bringup(frames):
    """NMT reset, boot-ups, SDO configuration, NMT start; returns the index after start."""
    first_master = find(frames, lambda cid, d: cid in MASTER_IDS)
    check(
        first_master is not None and frames[first_master] == (NMT, bytes([0x82, 0x00])),
        "first frame from the master is NMT reset communication 000#8200"
        + ("" if first_master is None else f" (got {frames[first_master][0]:03X}#{frames[first_master][1].hex().upper()})"),
    )
    reset = first_master or 0
    for node in (DRIVE, ENCODER):
        i = find(frames, lambda cid, d: cid == 0x700 + node and d == b"\x00", reset)
        check(i is not None, f"boot-up {0x700 + node:03X}#00 of node {node} after the reset")

    # SDO expedited upload of the identity 0x1018:1..4 (the driver's log shows them too).
    for node in (DRIVE, ENCODER):
        got = []
        for sub in (1, 2, 3, 4):
            req = find(frames, lambda cid, d: cid == 0x600 + node and d[:4] == bytes([0x40, 0x18, 0x10, sub]), reset)
            rsp = None if req is None else find(frames, lambda cid, d: cid == 0x580 + node and d[1:4] == bytes([0x18, 0x10, sub]), req)
            if rsp is not None and frames[rsp][1][0] & 0xE0 == 0x40:
                got.append(i32(frames[rsp][1], 4) & 0xFFFFFFFF)
        check(len(got) == 4, f"node {node}: SDO upload of 0x1018:1..4 answered ({', '.join(f'{v:#010x}' for v in got)})")

    def expedited_download(node, index, sub, value, size):
        # ccs=1, e=1, s=1, n=4-size: 0x2F (1 byte), 0x2B (2), 0x27 (3), 0x23 (4)
        cmd = 0x23 | ((4 - size) << 2)
        payload = bytes([cmd]) + index.to_bytes(2, "little") + bytes([sub]) + value.to_bytes(size, "little") + bytes(4 - size)
        req = find(frames, lambda cid, d: cid == 0x600 + node and d == payload, reset)
        ok_rsp = None
        if req is not None:
            rsp = find(frames, lambda cid, d: cid == 0x580 + node and d[1:4] == payload[1:4], req)
            ok_rsp = None if rsp is None else frames[rsp][1]
        text = f"{0x600 + node:03X}#{payload.hex().upper()}"
        check(
            ok_rsp is not None and ok_rsp[0] == 0x60,
            f"SDO download {index:#06x}:{sub:02X} = {value} on node {node} ({text}) answered "
            + ("by nothing" if ok_rsp is None else f"{0x580 + node:03X}#{ok_rsp.hex().upper()}"),
        )
        return req

    for node in (DRIVE, ENCODER):
        expedited_download(node, 0x1017, 0, 100, 2)
    mode = expedited_download(DRIVE, 0x6060, 0, 9, 1)
    if mode is not None:
        rsp = find(frames, lambda cid, d: cid == 0x581 and d[0] & 0xE0 == 0x40 and d[1:4] == bytes([0x61, 0x60, 0x00]), mode)
        check(rsp is not None and frames[rsp][1][4] == 9, "0x6061 (modes of operation display) read back as 9")

    start_all = find(frames, lambda cid, d: cid == NMT and d == b"\x01\x00", reset)
    starts = [find(frames, lambda cid, d, n=n: cid == NMT and d == bytes([0x01, n]), reset) for n in (DRIVE, ENCODER)]
    if start_all is not None:
        after = start_all
    elif None not in starts:
        after = max(starts)
    else:
        after = None
    check(after is not None, "NMT start (000#0100, or 000#0101 and 000#0102)")
    first_sync = find(frames, lambda cid, d: cid == SYNC)
    check(
        after is not None and first_sync is not None and first_sync > after,
        "no SYNC before NMT start",
    )
    return (after or 0) + 1


def split_cycles(frames, start):
    """One dict per SYNC: the TPDOs and the RPDO seen between it and the next SYNC."""
    cycles = []
    for cid, d in frames[start:]:
        if cid == SYNC:
            check_sync = len(d) == 0
            if not check_sync and not getattr(split_cycles, "warned", False):
                split_cycles.warned = True
                check(False, f"SYNC frames are empty (got 080#{d.hex()})")
            cycles.append({})
        elif cycles and cid in (TPDO1_DRIVE, TPDO2_DRIVE, TPDO1_ENC, RPDO1_DRIVE):
            c = cycles[-1]
            key = {TPDO1_DRIVE: "tpdo1", TPDO2_DRIVE: "tpdo2", TPDO1_ENC: "enc", RPDO1_DRIVE: "rpdo"}[cid]
            c.setdefault(key + "_count", 0)
            c[key + "_count"] += 1
            c[key] = d
    return cycles


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("--summary", required=True, help="sea-driver --summary JSON of the same run")
    ap.add_argument("--record", required=True, help="sea-driver --record CSV of the same run")
    ap.add_argument("--zd", type=float, default=0.6, help="desired stiffness Zd/Ks of the controller")
    ap.add_argument("--after-marker", type=lambda s: int(s, 16), default=None, help="ignore frames up to this COB-ID")
    ap.add_argument("--standstill-rpm", type=int, default=20, help="the rig's [quick_stop] standstill_rpm")
    ap.add_argument("--end-marker", type=lambda s: int(s, 16), default=None, help="ignore frames from this COB-ID on")
    a = ap.parse_args()

    frames, drops = parse_log(a.log, a.after_marker, a.end_marker)
    check(not drops, f"candump dropped no frames ({len(frames)} frames decoded)" + (f": {drops[0]}" if drops else ""))
    start = check_bringup(frames)
    cycles = split_cycles(frames, start)

    # --- process data counts: one TPDO of each kind per SYNC --------------------------
    n = len(cycles)
    counts = {k: sum(c.get(k + "_count", 0) for c in cycles) for k in ("tpdo1", "tpdo2", "enc", "rpdo")}
    check(n > 0 and all(abs(v - n) <= 2 for v in counts.values()), f"{n} SYNCs ≈ TPDO/RPDO counts {counts}")
    doubled = sum(1 for c in cycles if any(c.get(k + "_count", 0) > 1 for k in ("tpdo1", "enc", "rpdo")))
    check(doubled == 0, f"no cycle with two TPDOs/RPDOs of one kind ({doubled} found)")

    # --- CiA 402 sequencing as the drive saw it --------------------------------------
    cws = [u16(c["rpdo"], 0) for c in cycles if "rpdo" in c]
    seq = [cw for i, cw in enumerate(cws) if i == 0 or cws[i - 1] != cw]
    want = [0x0006, 0x0007, 0x000F, 0x0002]
    pos = 0
    for cw in seq:
        if pos < len(want) and cw == want[pos]:
            pos += 1
    check(pos == len(want), "controlwords pass 0x0006, 0x0007, 0x000F, then 0x0002: " + " ".join(f"{c:#06x}" for c in seq))
    check(bool(seq) and seq[-1] == 0x0000, "the last controlword is 0x0000 (disable voltage)")
    # The quick stop ends at standstill: the first disable voltage after the last
    # 0x0002 is sent only with the velocity actual (TPDO2) of its cycle at rest.
    qs = [i for i, c in enumerate(cycles) if "rpdo" in c and u16(c["rpdo"], 0) == 0x0002]
    if qs:
        off = next((i for i in range(qs[-1], len(cycles)) if "rpdo" in cycles[i] and u16(cycles[i]["rpdo"], 0) == 0x0000), None)
        v = i32(cycles[off]["tpdo2"], 0) if off is not None and "tpdo2" in cycles[off] else None
        check(
            v is not None and abs(v) <= a.standstill_rpm,
            f"disable voltage after the quick stop with the motor at rest: {v} rpm (<= {a.standstill_rpm})",
        )
    last_sw = next((u16(c["tpdo1"], 0) for c in reversed(cycles) if "tpdo1" in c), None)
    check(
        last_sw is not None and last_sw & 0x4F == 0x40,
        f"last statusword {last_sw:#06x} is switch on disabled (& 0x4F == 0x40)" if last_sw is not None else "a last statusword",
    )

    # --- rig quantities per SYNC, against the driver's own recording -----------------
    rows = []
    with open(a.record) as f:
        for r in csv.DictReader(f):
            rows.append(r)
    check(len(rows) == n, f"recording has one row per SYNC ({len(rows)} rows, {n} SYNCs)")
    worst = {"phi_h_rad": 0.0, "phi_m_rad": 0.0, "tau_h_nm": 0.0, "e_nm": 0.0}
    rpm_bad = mismatched = 0
    running_e = []
    for r in rows:
        k = int(r["cycle"])  # 1-based: cycle k is the k-th SYNC after NMT start
        c = cycles[k - 1] if 1 <= k <= n else {}
        if "tpdo1" not in c or "enc" not in c or "rpdo" not in c:
            mismatched += 1
            continue
        ph, pm = phi_h(i32(c["enc"], 0)), phi_m(i32(c["tpdo1"], 2))
        tau_h = KS * (pm - ph)
        e = -a.zd * KS * ph - tau_h
        for col, v in (("phi_h_rad", ph), ("phi_m_rad", pm), ("tau_h_nm", tau_h), ("e_nm", e)):
            worst[col] = max(worst[col], abs(v - float(r[col])))
        if int(r["statusword"]) != u16(c["tpdo1"], 0):
            mismatched += 1
        # target rpm = round(omega_d * gear * 60 / 2pi), omega_d printed to 1e-6
        rpm = i32(c["rpdo"], 2)
        if abs(rpm - float(r["omega_d_rad_s"]) * GEAR * 60 / (2 * math.pi)) > 0.5 + 1e-3:
            rpm_bad += 1
        if r["state"] == "running":
            running_e.append((k, e, u16(c["rpdo"], 0)))
    check(mismatched == 0, f"every recorded cycle has its SYNC's TPDOs/RPDO and statusword ({mismatched} not)")
    # The recording prints 9 decimals: a match to 1e-9 means the same bits up to rounding.
    for col, w in worst.items():
        check(w <= 1.000001e-9, f"{col} recomputed from the frames matches the recording (max diff {w:.1e})")
    check(rpm_bad == 0, f"RPDO target velocity = round(omega_d*14*60/2pi) in every cycle ({rpm_bad} not)")

    # --- Table 2's max |e| --------------------------------------------------------------
    with open(a.summary) as f:
        summary = json.load(f)
    reported = summary["table2"]["max_abs_e_nm"]
    check(len(running_e) == summary["table2"]["samples"], f"{len(running_e)} running cycles = table2.samples {summary['table2']['samples']}")
    check(all(cw == 0x000F for _, _, cw in running_e), "every running cycle's RPDO carries controlword 0x000F")
    mine = max((abs(e) for _, e, _ in running_e), default=float("nan"))
    rel = abs(mine - reported) / reported if reported else float("inf")
    check(rel <= 0.01, f"max |e| over the running cycles: decoded {mine:.6g} Nm, driver's summary {reported:.6g} Nm ({rel * 100:.3f} %)")
    # The same from the bus alone: cycles with controlword 0x000F and a nonzero command
    # (includes the 0.2 s ramp, so it can only be >= the running window's).
    bus_only = [
        abs(-a.zd * KS * phi_h(i32(c["enc"], 0)) - KS * (phi_m(i32(c["tpdo1"], 2)) - phi_h(i32(c["enc"], 0))))
        for c in cycles
        if "rpdo" in c and "tpdo1" in c and "enc" in c and u16(c["rpdo"], 0) == 0x000F and i32(c["rpdo"], 2) != 0
    ]
    bus_max = max(bus_only, default=float("nan"))
    check(bus_max >= mine - 1e-12, f"bus-only window (0x000F, nonzero command, {len(bus_only)} cycles): max |e| {bus_max:.6g} Nm >= running window's")
    print(f"decode: max_abs_e_nm decoded={mine:.9g} summary={reported:.9g} bus_only={bus_max:.9g} sync={n}")

    if failures:
        print(f"decode: {len(failures)} check(s) failed", file=sys.stderr)
        return 1
    print("decode: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())

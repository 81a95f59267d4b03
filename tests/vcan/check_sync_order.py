#!/usr/bin/env python3
"""Checks a real-time run's candump log against its recording: the bus's own order.

Usage: check_sync_order.py BUS.log RUN.csv [--drive 1] [--encoder 2] [--min-fresh 0]
           [--deadline-us 700] [--min-fresh-in-time 90] [--min-in-time 50]

For every SYNC (0x080) in the log, the frames up to the next SYNC are that cycle's on
the bus; the n-th SYNC is the recording's cycle n (the loop sends one SYNC per cycle,
bring-up sends none). Prints:
  - the share of cycles whose RPDO1 follows all three TPDOs of its SYNC on the bus (the
    issue saw RPDO1 before them in 84-99 % of cycles before the fix);
  - SYNC to last TPDO and SYNC to RPDO1 times on the bus;
  - the cycles answered in time: all three TPDOs on the bus within --deadline-us of
    their SYNC (the loop's input deadline, 0.7 of the 1 ms period), and the share of
    them the loop recorded fresh.
Fails (exit 1) when more than --max-disagree percent of the cycles the loop recorded
as fresh (no missing flag) do not have their three TPDOs between their SYNC and their
RPDO1 in candump's log (the loop would have claimed inputs it did not have), when the
log and the recording disagree on the number of cycles, when fewer than
--min-fresh-in-time percent of the cycles answered in time are fresh (the loop did not
wait for inputs that were there), when fewer than --min-in-time cycles were answered
in time (too few to judge), or when fewer than --min-fresh percent of all cycles are
fresh (off by default: that share follows how fast the host lets the simulator answer,
not the loop).
"""
import argparse
import csv
import sys

MISSING = 2 | 4 | 8


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("log")
    ap.add_argument("csv")
    ap.add_argument("--drive", type=int, default=1)
    ap.add_argument("--encoder", type=int, default=2)
    ap.add_argument("--min-fresh", type=float, default=0.0)
    ap.add_argument("--deadline-us", type=float, default=700.0)
    ap.add_argument("--min-fresh-in-time", type=float, default=90.0)
    ap.add_argument("--min-in-time", type=int, default=50)
    # vcan has no single order across CPUs: a frame sent on one CPU while the SYNC is
    # sent on the other can reach candump's socket before the SYNC and the driver's
    # after it. Such a TPDO answers an older SYNC (its sender was behind); the driver
    # cannot tell, and candump sees it differently: tolerated up to this share.
    ap.add_argument("--max-disagree", type=float, default=1.0)
    a = ap.parse_args()
    tpdos = {f"{0x180 + a.drive:03X}", f"{0x280 + a.drive:03X}", f"{0x180 + a.encoder:03X}"}
    rpdo = f"{0x200 + a.drive:03X}"
    frames = []
    for line in open(a.log):
        p = line.split()
        if len(p) < 3 or "#" not in p[2]:
            continue
        frames.append((float(p[0].strip("()")), p[2].split("#")[0].upper()))
    syncs = [i for i, (_, c) in enumerate(frames) if c == "080"]
    with open(a.csv) as f:
        flags = [int(r["flags"]) for r in csv.DictReader(f)]
    ok = True
    if len(syncs) != len(flags):
        print(f"order: FAIL: {len(syncs)} SYNCs on the bus, {len(flags)} cycles recorded")
        ok = False
    after = claimed_bad = in_time = fresh_in_time = 0
    to_tpdo, to_rpdo = [], []
    bounds = syncs + [len(frames)]
    for n, (a0, b0) in enumerate(zip(bounds, bounds[1:])):
        seg = frames[a0 + 1 : b0]
        ids = [c for _, c in seg]
        r = ids.index(rpdo) if rpdo in ids else len(ids)
        complete = tpdos <= set(ids[:r])
        after += complete
        if r < len(ids):
            to_rpdo.append((seg[r][0] - frames[a0][0]) * 1e6)
        t = [ts for ts, c in seg[:r] if c in tpdos]
        # Answered in time: each TPDO's first copy after the SYNC within the deadline,
        # whether or not the RPDO1 came first (a loop that did not wait sends it first).
        first = {}
        for ts, c in seg:
            first.setdefault(c, ts)
        if tpdos <= first.keys() and max(first[c] for c in tpdos) - frames[a0][0] <= a.deadline_us * 1e-6:
            in_time += 1
            fresh_in_time += n < len(flags) and flags[n] & MISSING == 0
        if complete:
            to_tpdo.append((max(t) - frames[a0][0]) * 1e6)
        if n < len(flags) and flags[n] & MISSING == 0 and not complete:
            claimed_bad += 1
            if claimed_bad <= 5:
                print(f"order: cycle {n + 1} recorded fresh, but on the bus: {' '.join(ids[: r + 1])}")
    cycles = len(bounds) - 1
    fresh = sum(1 for x in flags if x & MISSING == 0)
    q = lambda v, x: sorted(v)[min(len(v) - 1, int(x * len(v)))] if v else float("nan")
    print(f"order: RPDO1 after all three TPDOs of its SYNC in {after} of {cycles} cycles ({100 * after / max(cycles, 1):.2f} %)")
    print(f"order: SYNC to last TPDO p50 {q(to_tpdo, .5):.0f} us, p99 {q(to_tpdo, .99):.0f} us; SYNC to RPDO1 p50 {q(to_rpdo, .5):.0f} us, p99 {q(to_rpdo, .99):.0f} us")
    print(f"order: fresh cycles in the recording {fresh} of {len(flags)} ({100 * fresh / max(len(flags), 1):.2f} %)")
    print(f"order: cycles recorded fresh without their TPDOs before RPDO1 in candump's view: {claimed_bad}")
    print(f"order: answered within {a.deadline_us:.0f} us of their SYNC {in_time} of {cycles} cycles, recorded fresh {fresh_in_time} of them ({100 * fresh_in_time / max(in_time, 1):.2f} %)")
    if 100 * claimed_bad > a.max_disagree * max(len(flags), 1):
        print(f"order: FAIL: more than {a.max_disagree} % of the cycles")
        ok = False
    if in_time < a.min_in_time:
        print(f"order: FAIL: only {in_time} cycles answered within {a.deadline_us:.0f} us, fewer than {a.min_in_time}: too few to judge the loop (the host starves the simulator)")
        ok = False
    elif 100 * fresh_in_time < a.min_fresh_in_time * in_time:
        print(f"order: FAIL: fewer than {a.min_fresh_in_time} % of the cycles answered in time are fresh")
        ok = False
    if 100 * fresh < a.min_fresh * max(len(flags), 1):
        print(f"order: FAIL: fewer than {a.min_fresh} % fresh cycles")
        ok = False
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

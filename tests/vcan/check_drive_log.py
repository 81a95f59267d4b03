#!/usr/bin/env python3
"""Check a candump log of sea-driver against the python canopen drive (canopen_drive.py).

Usage: check_drive_log.py LOG --expect run|heartbeat-loss [--drive-id 1] [--min-cycles 1000]

Reads a `candump -L` log and judges what the master did, from the bus alone:
- both runs: the RPDO1 controlwords (0x200 + drive id) go 0x0006 -> 0x0007 -> 0x000F
  (repeats aside, nothing else between), and the drive's TPDO1 (0x180 + id) reports
  Operation enabled;
- `run`: at least --min-cycles SYNCs each answered by the drive and encoder TPDOs and
  an RPDO with enable operation, and the drive's last statusword is Switch on disabled;
- `heartbeat-loss`: the drive's heartbeat (0x700 + id) stops while the loop runs, and
  after its last heartbeat the master stops commanding: an RPDO without enable
  operation (quick stop 0x0002 or disable voltage 0x0000) comes, no RPDO with enable
  operation follows it, and the last RPDO has target velocity 0.
The statusword and controlword sit in the first two bytes of TPDO1 and RPDO1 (the
layout the driver configures by default). Prints PASS/FAIL lines; exit 1 if any failed.
"""

import argparse
import sys

failures = []


def check(ok, what):
    print(f"drive-log: {'PASS' if ok else 'FAIL'}: {what}")
    if not ok:
        failures.append(what)
    return ok


def frames(path):
    """(index, cob, payload) of every standard frame in a candump -L log."""
    out = []
    with open(path) as f:
        for line in f:
            parts = line.split()
            if len(parts) < 3 or "#" not in parts[2]:
                continue
            ident, data = parts[2].split("#", 1)
            if len(ident) > 3 or data.startswith("R"):
                continue  # extended ids (the suite's markers), remote frames
            out.append((len(out), int(ident, 16), bytes.fromhex(data)))
    return out


def state(sw):
    if sw & 0x4F == 0x40:
        return "switch_on_disabled"
    if sw & 0x4F == 0x08:
        return "fault"
    if sw & 0x4F == 0x0F:
        return "fault_reaction_active"
    return {0x21: "ready_to_switch_on", 0x23: "switched_on", 0x27: "operation_enabled",
            0x07: "quick_stop_active"}.get(sw & 0x6F, f"{sw:#06x}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("--expect", choices=("run", "heartbeat-loss"), required=True)
    ap.add_argument("--drive-id", type=int, default=1)
    ap.add_argument("--encoder-id", type=int, default=2)
    ap.add_argument("--sync-cob-id", type=lambda s: int(s, 0), default=0x080)
    ap.add_argument("--min-cycles", type=int, default=1000)
    a = ap.parse_args()

    fs = frames(a.log)
    rpdo_cob, tpdo1, tpdo2 = 0x200 + a.drive_id, 0x180 + a.drive_id, 0x280 + a.drive_id
    enc, hb = 0x180 + a.encoder_id, 0x700 + a.drive_id
    rpdos = [(i, int.from_bytes(d[0:2], "little"), int.from_bytes(d[2:6], "little", signed=True))
             for i, c, d in fs if c == rpdo_cob and len(d) >= 6]
    statuswords = [(i, int.from_bytes(d[0:2], "little")) for i, c, d in fs if c == tpdo1 and len(d) >= 2]
    print(f"drive-log: {len(fs)} frames, {len(rpdos)} RPDOs, {len(statuswords)} drive TPDO1s")
    if not check(rpdos and statuswords, "the log holds RPDO1 and TPDO1 frames of the drive"):
        return 1

    # The enable sequence: the controlwords with repeats collapsed, up to the first 0x0F.
    seq = []
    for _, cw, _ in rpdos:
        if not seq or seq[-1] != cw:
            seq.append(cw)
    first_enable = seq.index(0x000F) if 0x000F in seq else None
    lead = seq[: first_enable + 1] if first_enable is not None else seq
    check(first_enable is not None and lead[-3:] == [0x0006, 0x0007, 0x000F],
          "enable through shutdown 0x0006 -> switch on 0x0007 -> enable operation 0x000F: "
          + " -> ".join(f"{c:#06x}" for c in lead[-6:]))
    enabled = [i for i, sw in statuswords if state(sw) == "operation_enabled"]
    check(bool(enabled), f"the drive reports Operation enabled ({len(enabled)} TPDO1s)")

    # Cycles exchanged in Operation enabled: a SYNC, then before the next SYNC the drive's
    # TPDO1/TPDO2, the encoder's TPDO1 and an RPDO1 with enable operation.
    cycles, seen = 0, None
    for _, c, d in fs + [(None, a.sync_cob_id, b"")]:
        if c == a.sync_cob_id:
            if seen is not None and {tpdo1, tpdo2, enc, "enable"} <= seen:
                cycles += 1
            seen = set()
        elif seen is not None:
            if c == rpdo_cob and len(d) >= 2 and int.from_bytes(d[0:2], "little") & 0x8F == 0x0F:
                seen.add("enable")
            elif c == tpdo1 and len(d) >= 2 and state(int.from_bytes(d[0:2], "little")) == "operation_enabled":
                seen.add(c)
            elif c in (tpdo2, enc):
                seen.add(c)
    last_sw = statuswords[-1][1]

    if a.expect == "run":
        check(cycles >= a.min_cycles, f"{cycles} complete cycles in Operation enabled (want >= {a.min_cycles})")
        check(state(last_sw) == "switch_on_disabled",
              f"the drive's last statusword {last_sw:#06x} is {state(last_sw)} (want switch_on_disabled)")
        check(rpdos[-1][1] & 0x02 == 0 or rpdos[-1][1] & 0x06 == 0x02,
              f"the last RPDO is quick stop or disable voltage ({rpdos[-1][1]:#06x})")
    else:
        beats = [i for i, c, d in fs if c == hb]
        check(bool(beats), f"the drive's heartbeat {hb:#05x} is on the bus before it stops ({len(beats)} frames)")
        last_beat = beats[-1] if beats else -1
        check(any(i > last_beat for i in enabled),
              "the loop still ran with the drive enabled after its last heartbeat (the heartbeat stopped, not the drive)")
        after = [(i, cw, v) for i, cw, v in rpdos if i > last_beat]
        stop_at = next((k for k, (_, cw, _) in enumerate(after) if cw & 0x8F != 0x0F), None)
        check(stop_at is not None,
              "after the drive's last heartbeat the master sent an RPDO without enable operation: "
              + (f"{after[stop_at][1]:#06x}" if stop_at is not None else "none"))
        if stop_at is not None:
            later = after[stop_at:]
            again = [cw for _, cw, _ in later if cw & 0x8F == 0x0F]
            check(not again, f"no RPDO with enable operation after it ({len(later)} RPDOs, {len(again)} enabling)")
            codes = sorted({cw for _, cw, _ in later})
            check(all(cw & 0x02 == 0 or cw & 0x06 == 0x02 for cw in codes),
                  "the RPDOs after it are quick stop / disable voltage only: " + ", ".join(f"{c:#06x}" for c in codes))
            check(later[-1][2] == 0, f"the last RPDO's target velocity is 0 ({later[-1][2]} rpm)")
        print(f"drive-log: note: {cycles} complete cycles in Operation enabled; "
              f"last drive statusword {last_sw:#06x} ({state(last_sw)})")

    if failures:
        print(f"drive-log: {len(failures)} check(s) failed", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Talk to a running vcan-sim with a third-party CANopen stack (the `canopen` package).

Usage: canopen_peer.py [--channel vcan0] [--eds-dir vcan-sim/eds]

The simulator's nodes are checked the way an off-the-shelf master would see them, with
their own EDS files and none of the project's code: NMT reset communication and boot-up,
SDO uploads of the identity and the mode display, an SDO download of the mode, and the
SDO abort of a write to a read-only object. Every check prints a PASS/FAIL line; exit
status 1 if any failed (including when the `canopen` package is missing: in CI that is
an install failure to fix, not a reason to skip).
"""

import argparse
import os
import sys
import threading

failures = []


def check(ok, what):
    print(f"canopen-peer: {'PASS' if ok else 'FAIL'}: {what}")
    if not ok:
        failures.append(what)
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--eds-dir", default="vcan-sim/eds")
    ap.add_argument("--timeout", type=float, default=10.0, help="s per SDO answer / boot-up (the guest is slow)")
    a = ap.parse_args()

    try:
        import canopen
    except ImportError as e:
        check(False, f"import canopen ({e}; install it with `python3 -m pip install canopen python-can`)")
        return 1
    print(f"canopen-peer: canopen {canopen.__version__}")

    network = canopen.Network()
    network.connect(interface="socketcan", channel=a.channel)
    try:
        drive = network.add_node(1, os.path.join(a.eds_dir, "drive.eds"))
        encoder = network.add_node(2, os.path.join(a.eds_dir, "encoder.eds"))
        for node in (drive, encoder):
            node.sdo.RESPONSE_TIMEOUT = a.timeout

        # Subscribe to the boot-ups before the reset: canopen's wait_for_bootup only sees
        # messages that arrive after it is called, which races with a fast simulator.
        booted = {1: threading.Event(), 2: threading.Event()}

        def on_error_control(can_id, data, _timestamp):
            if data[:1] == b"\x00":
                booted[can_id - 0x700].set()

        for node_id in booted:
            network.subscribe(0x700 + node_id, on_error_control)
        network.nmt.send_command(0x82)  # reset communication, all nodes
        for node_id, ev in booted.items():
            check(ev.wait(a.timeout), f"boot-up of node {node_id} after NMT reset communication")

        for name, node in (("drive", drive), ("encoder", encoder)):
            vendor = node.sdo[0x1018][1].raw
            check(vendor == 0x5EA0, f"{name}: SDO upload 0x1018:01 vendor id = {vendor:#010x}")

        mode = drive.sdo[0x6061].raw
        print(f"canopen-peer: drive 0x6061 before = {mode}")
        drive.sdo[0x6060].raw = 9
        mode = drive.sdo[0x6061].raw
        check(mode == 9, f"drive: SDO download 0x6060 = 9, then 0x6061 reads {mode}")

        try:
            drive.sdo[0x6041].raw = 0x000F  # statusword: read-only (ro in drive.eds)
            check(False, "drive: writing read-only 0x6041 was accepted (expected an SDO abort)")
        except canopen.SdoAbortedError as e:
            check(e.code == 0x06010002, f"drive: writing 0x6041 aborted with {e.code:#010x} (want 0x06010002, write to a read-only object)")
        except Exception as e:  # noqa: BLE001 - any other outcome is the failure to report
            check(False, f"drive: writing 0x6041 raised {type(e).__name__}: {e} (want SdoAbortedError 0x06010002)")
    finally:
        network.disconnect()

    if failures:
        print(f"canopen-peer: {len(failures)} check(s) failed", file=sys.stderr)
        return 1
    print("canopen-peer: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Self-test of the python canopen drive (canopen_drive.py) with a python canopen master.

Usage: canopen_drive_test.py [--interface virtual] [--channel sea-peer-test]

The drive and encoder of canopen_drive.py and a `canopen` master on one python-can bus
(by default python-can's in-process virtual bus, so it runs anywhere; acceptance 9 runs
it before the driver does). The master configures a layout other than the EDS default,
the CiA 301 way, and checks that the peer sends and decodes exactly that; that the peer
refuses what CiA 301 forbids with the standard abort codes; the CiA 402 enable sequence
and statusword; and that the consumer heartbeat trips with EMCY 0x8130 and a fault.
Behaviour is judged, with generous waits (the guest is slow), never speed. PASS/FAIL
lines; exit 1 if any failed.
"""

import argparse
import os
import queue
import struct
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import canopen_drive  # noqa: E402

failures = []


def check(ok, what):
    print(f"drive-test: {'PASS' if ok else 'FAIL'}: {what}")
    if not ok:
        failures.append(what)
    return ok


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--interface", default="virtual")
    ap.add_argument("--channel", default=f"sea-peer-test-{os.getpid()}")
    a = ap.parse_args()
    import canopen

    peer = canopen_drive.start(canopen_drive.options([]), a.interface, a.channel)
    master = canopen.Network()
    frames = queue.Queue()

    def watch(cob_id, data, _ts):
        frames.put((cob_id, bytes(data)))

    master.connect(interface=a.interface, channel=a.channel)
    try:
        for cob in (0x181, 0x281, 0x182, 0x081, 0x701):
            master.subscribe(cob, watch)
        eds = os.path.join(os.path.dirname(os.path.abspath(__file__)), "py-eds", "py-drive.eds")
        drive = master.add_node(1, eds)
        drive.sdo.RESPONSE_TIMEOUT = 10.0

        def expect_abort(what, code, fn):
            try:
                fn()
                check(False, f"{what}: accepted (want abort {code:#010x})")
            except canopen.SdoAbortedError as e:
                check(e.code == code, f"{what}: abort {e.code:#010x} (want {code:#010x})")

        def w(index, sub, value):
            (drive.sdo[index][sub] if sub is not None else drive.sdo[index]).raw = value

        def r(index, sub=None):
            return (drive.sdo[index][sub] if sub is not None else drive.sdo[index]).raw

        def sync_and_collect(n_expected=3):
            while not frames.empty():
                frames.get()
            master.send_message(0x080, b"")
            got, deadline = {}, time.monotonic() + 10
            while len(got) < n_expected and time.monotonic() < deadline:
                try:
                    c, d = frames.get(timeout=0.5)
                except queue.Empty:
                    continue
                got[c] = d
            return got

        # Objects a standard drive may lack: this one lacks them.
        expect_abort("0x2000:00 (vendor RPDO timeout)", 0x06020000, lambda: drive.sdo.download(0x2000, 0, struct.pack("<H", 20)))
        try:
            drive.sdo.download(0x1400, 5, struct.pack("<H", 20))
            check(False, "0x1400:05 (RPDO event timer): accepted (want abort 0x06090011)")
        except canopen.SdoAbortedError as e:
            check(e.code == 0x06090011, f"0x1400:05 (RPDO event timer): abort {e.code:#010x} (want 0x06090011)")

        # CiA 301 rules of PDO mapping.
        expect_abort("mapping entry while TPDO1 is valid", 0x08000022, lambda: w(0x1A00, 1, 0x60640020))
        expect_abort("COB-ID change while TPDO1 is valid", 0x06090030, lambda: w(0x1800, 1, 0x191))
        w(0x1800, 1, 0x80000181)
        expect_abort("mapping entry while the count is not 0", 0x08000022, lambda: w(0x1A00, 1, 0x60640020))
        w(0x1A00, 0, 0)
        expect_abort("mapping a non-mappable object (0x6085)", 0x06040041, lambda: w(0x1A00, 1, 0x60850020))
        expect_abort("mapping an object with the wrong length", 0x06040041, lambda: w(0x1A00, 1, 0x60410020))
        # A different layout: position first, then the statusword.
        w(0x1A00, 1, 0x60640020)
        w(0x1A00, 2, 0x60410010)
        w(0x1A00, 3, 0x606C0020)
        expect_abort("a mapping over 64 bits", 0x06040042, lambda: w(0x1A00, 0, 3))
        w(0x1A00, 3, 0)
        w(0x1A00, 0, 2)
        w(0x1800, 2, 1)
        expect_abort("transmission type 255 (event-driven, not implemented)", 0x06090030, lambda: w(0x1800, 2, 255))
        w(0x1800, 1, 0x181)
        check((r(0x1A00, 0), r(0x1A00, 1), r(0x1A00, 2), r(0x1800, 1)) == (2, 0x60640020, 0x60410010, 0x181),
              "the new TPDO1 mapping reads back")
        # RPDO1: target velocity first, then the controlword.
        w(0x1400, 1, 0x80000201)
        w(0x1600, 0, 0)
        w(0x1600, 1, 0x60FF0020)
        w(0x1600, 2, 0x60400010)
        w(0x1600, 0, 2)
        w(0x1400, 1, 0x201)
        w(0x6060, None, 9)
        check(r(0x6061) == 9, "mode 0x6060 = 9 shows in 0x6061")
        expect_abort("mode 3 (not supported)", 0x06090030, lambda: w(0x6060, None, 3))

        got = sync_and_collect()
        check(not got, f"no PDO before NMT start ({sorted(hex(c) for c in got)})")
        master.nmt.send_command(0x01)
        time.sleep(0.5)
        got = sync_and_collect()
        t1 = got.get(0x181, b"")
        check(len(t1) == 6, f"TPDO1 has the configured 6 bytes ({t1.hex()})")
        if len(t1) == 6:
            sw = struct.unpack_from("<H", t1, 4)[0]
            check(sw & 0x4F == 0x40, f"statusword at byte 4 (the new layout) is switch on disabled: {sw:#06x}")

        def command(cw, target=0):
            master.send_message(0x201, struct.pack("<iH", target, cw))
            got = sync_and_collect()  # latched at this SYNC
            return struct.unpack_from("<H", got.get(0x181, b"\0" * 6), 4)[0]

        states = [command(cw) & 0x6F for cw in (0x06, 0x07, 0x0F)]
        check(states == [0x21, 0x23, 0x27],
              "shutdown / switch on / enable operation: ready to switch on, switched on, operation enabled "
              f"({', '.join(hex(s) for s in states)})")
        for _ in range(200):
            sw = command(0x0F, 1000)
        got = sync_and_collect()
        v = struct.unpack_from("<i", got.get(0x281, b"\0" * 4), 0)[0]
        check(900 <= v <= 1100, f"velocity actual follows the target 1000 rpm after 0.2 s: {v} rpm")

        # Consumer heartbeat: master 0x7F within 300 ms; one heartbeat arms it, silence trips it.
        w(0x1016, 1, (0x7F << 16) | 300)
        master.send_message(0x77F, b"\x05")
        emcy, deadline = None, time.monotonic() + 20
        while emcy is None and time.monotonic() < deadline:
            master.send_message(0x201, struct.pack("<iH", 1000, 0x0F))
            master.send_message(0x080, b"")
            try:
                while True:
                    c, d = frames.get(timeout=0.05)
                    if c == 0x081 and d[:2] != b"\0\0":
                        emcy = d
                        break
            except queue.Empty:
                pass
        check(emcy is not None and emcy[:2] == b"\x30\x81",
              f"EMCY 0x8130 once the master's heartbeat is overdue ({emcy.hex() if emcy else 'none'})")
        sw, deadline = 0, time.monotonic() + 20
        while sw & 0x4F != 0x08 and time.monotonic() < deadline:
            sw = command(0x0F, 1000)
        check(sw & 0x4F == 0x08, f"then fault (0x6007 = 1) after the ramp: statusword {sw:#06x}")
        check(command(0x0F) & 0x4F == 0x08, "enable operation does not leave fault")
        command(0x00)
        check(command(0x80) & 0x4F == 0x40, "fault reset (rising bit 7) -> switch on disabled")

        # The producer heartbeat from 0x1017.
        w(0x1017, None, 50)
        deadline, beat = time.monotonic() + 10, False
        while not beat and time.monotonic() < deadline:
            try:
                beat = frames.get(timeout=0.5)[0] == 0x701
            except queue.Empty:
                pass
        check(beat, "0x1017 = 50 ms starts the heartbeat 0x701")
    finally:
        peer.running = False
        for node in peer.nodes:
            node.nmt.stop_heartbeat()
        master.disconnect()
        peer.network.disconnect()

    if failures:
        print(f"drive-test: {len(failures)} check(s) failed", file=sys.stderr)
        return 1
    print("drive-test: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())

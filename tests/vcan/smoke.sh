#!/usr/bin/env bash
# Smoke check for a vcan0 environment: run as `tests/vcan/in-vm tests/vcan/smoke.sh`.
# Checks that vcan0 is up and that a frame sent with cansend reaches candump.
set -euo pipefail

fail() {
	echo "smoke: FAIL: $*" >&2
	exit 1
}

link=$(ip link show vcan0) || fail "no vcan0 interface"
# A vcan link reports state UNKNOWN, so check the UP flag instead.
[[ $link == *"<"*UP*">"* ]] || fail "vcan0 is not up: $link"
echo "smoke: vcan0 is up"

out=$(mktemp)
trap 'rm -f "$out"' EXIT
# -n 1: exit after one frame; timeout guards against a frame that never comes.
timeout 60 candump -n 1 vcan0 >"$out" &
dump=$!
# candump needs a moment to bind its socket (the guest is slow): resend until
# it has seen a frame or exited.
for _ in $(seq 1 50); do
	cansend vcan0 123#DEADBEEF
	kill -0 "$dump" 2>/dev/null || break
	sleep 0.2
done
wait "$dump" || fail "candump exited with $? (output: $(cat "$out"))"
grep -Eq 'vcan0 +123 +\[4\] +DE AD BE EF' "$out" || fail "unexpected candump output: $(cat "$out")"
echo "smoke: candump saw: $(cat "$out")"
echo "smoke: ok"

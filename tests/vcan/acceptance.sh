#!/usr/bin/env bash
# Acceptance checks of the whole stack on a real-kernel vcan0 (run by tests/vcan/run
# inside the qemu guest, after smoke.sh; the binaries are built on the host first):
#   1. the acceptance scenarios through sea-scenario on vcan0 (Table 2 into target/vcan-results/)
#   2. sea-driver and vcan-sim as two processes, the bus traffic recorded by candump and
#      re-decoded by an independent decoder (tests/vcan/decode_candump.py)
#   3. determinism: a second identical run records the same cycles
#   4. refusals: no nodes on the bus, a rig demanding more hand damping, an unknown key
#   5. a third-party CANopen stack (python canopen) against the simulator
#   6. SIGKILL of the driver mid-run: the drive's own watchdog stops the motor
#   7. a fault injected through vcan-sim's control socket: the driver stops and says why
#   8. a short soak through the binaries: nothing lost, memory flat
#   9. a drive and an encoder on python canopen (tests/vcan/canopen_drive.py, standard
#      objects only): brought up, enabled, 1000+ cycles, disabled; then its heartbeat stops
#  10. real time (no lockstep): the SocketCAN receive's sub-millisecond waits, and a
#      1 kHz run whose cycles use their own SYNC's TPDOs, checked against candump
# Every check prints one PASS/FAIL line; the script exits 1 if any failed. Behaviour is
# judged, never timing: the guest is 5-20x slower than the host.
#
# Environment:
#   SEA_PYTHON          python3 with canopen/python-can (tests/vcan/run passes the host's;
#                       the pyenv shim is too slow in the guest)
#   SEA_VCAN_SCENARIOS  scenario files for check 1 (default: tests/scenarios/*.toml)
#   SEA_VCAN_ONLY       run only these checks, e.g. "2 3"
#   SEA_RT_MIN_FRESH    check 10's least share of fresh cycles of all, % (default 0, off:
#                       see check_realtime)
set -euo pipefail
cd "$(dirname "$0")/../.."

BIN=target/release
OUT=target/vcan-results
WORK=$OUT/acceptance
PY=${SEA_PYTHON:-$(command -v python3)}
# A shipped design that passes the driver's whole check (the plant family included).
CONTROLLER=controllers/tuned-order3-0.6.toml
# Check 1 runs every scenario (all pass on the in-memory bus); SEA_VCAN_SCENARIOS narrows it.
# Extended (29-bit) ids that no CANopen node reacts to, sent around each candump so
# that the decoder sees exactly one run: the start marker proves candump is bound, the
# end marker that it has drained its socket.
MARK_START=1FFFFFF0
MARK_END=1FFFFFF1

rm -rf "$WORK"
mkdir -p "$WORK"
# candump writes every frame; over the guest's 9p root that is slow enough to drop
# frames, so it logs to tmpfs and the log is copied to $WORK afterwards.
SHM=$(mktemp -d /dev/shm/sea-acceptance.XXXXXX)
# Heartbeat supervision is the one wall-clock rule left in a lockstep run: with the
# default 3 x 100 ms a scheduling hiccup of the slow guest (gaps of 240 ms are common)
# faults the run. The rig keeps the 100 ms heartbeats (the decoder checks 0x1017 = 100)
# and only allows 30 periods without one.
# The simulator's own rig file comes first: it adds the simulated drive's vendor RPDO
# timeout 0x2000 (`[[drive.sdo]]`), which the driver writes only because a rig file asks.
GUEST_RIG=$WORK/rig-guest.toml
{
	printf '# slow qemu guest: tolerate long heartbeat gaps\n'
	cat vcan-sim/rig.toml
	printf '[bus]\nheartbeat_timeout_periods = 30\n'
} >"$GUEST_RIG"

BG=() # background processes still running (killed on exit)
cleanup() {
	set +e
	for p in "${BG[@]}"; do kill -INT "$p" 2>/dev/null; done
	for p in "${BG[@]}"; do wait "$p" 2>/dev/null; done
	rm -rf "$SHM"
}
trap cleanup EXIT

FAILED=()
pass() { echo "acceptance: PASS: $*"; }
fail() {
	echo "acceptance: FAIL: $*"
	FAILED+=("$*")
}
forget() { # drop pid $1 from BG once it has been waited for
	local keep=() p
	for p in "${BG[@]}"; do [[ $p == "$1" ]] || keep+=("$p"); done
	BG=("${keep[@]}")
}
# Wait (behaviour, not time: up to a generous limit) until file $1 contains $2; give up
# early if process $3 (optional) has exited.
wait_for() {
	for _ in $(seq 1 600); do
		grep -q -- "$2" "$1" 2>/dev/null && return 0
		[[ -z ${3:-} ]] || kill -0 "$3" 2>/dev/null || return 1
		sleep 0.1
	done
	return 1
}

# --- background helpers -------------------------------------------------------------

# start_sim LOG [ARGS...]: vcan-sim on vcan0; returns once it is listening (its startup
# line is printed after the socket is open). Sets SIM.
start_sim() {
	local log=$1
	shift
	"$BIN/vcan-sim" --can vcan0 --lockstep "$@" >"$log" 2>&1 &
	SIM=$!
	BG+=("$SIM")
	wait_for "$log" "SYNC-locked" || {
		echo "vcan-sim did not start: $(cat "$log")" >&2
		return 1
	}
}
# stop LOG PID: SIGINT (both vcan-sim and candump stop cleanly on it), wait, report.
stop() {
	local rc=0
	kill -INT "$1" 2>/dev/null || true
	wait "$1" || rc=$?
	forget "$1"
	return $rc
}

# start_candump LOG: candump of vcan0 into LOG; returns once it has seen the start
# marker. -d reports kernel drops in the log, -r enlarges the socket buffer (root).
start_candump() {
	local log=$1
	candump -L -d -r 16777216 vcan0 >"$log" &
	DUMP=$!
	BG+=("$DUMP")
	for _ in $(seq 1 300); do
		cansend vcan0 "$MARK_START#00"
		grep -q "$MARK_START#" "$log" && return 0
		sleep 0.1
	done
	echo "candump never saw the start marker" >&2
	return 1
}
# stop_candump LOG: send the end marker, let candump drain its backlog to it, stop it.
stop_candump() {
	local log=$1
	cansend vcan0 "$MARK_END#00"
	wait_for "$log" "$MARK_END#" || echo "candump never saw the end marker" >&2
	stop "$DUMP"
}

# run_driver NAME [ARGS...]: sea-driver with the standard scripted-run options, output
# in $WORK/NAME.{out,err}; returns the driver's exit status.
run_driver() {
	local name=$1
	shift
	local rc=0
	"$BIN/sea-driver" --can vcan0 --no-socket "$@" >"$WORK/$name.out" 2>"$WORK/$name.err" || rc=$?
	return $rc
}

# --- 1. scenarios -------------------------------------------------------------------
check_scenarios() {
	local files=(tests/scenarios/*.toml) rc=0
	[[ -z ${SEA_VCAN_SCENARIOS:-} ]] || read -ra files <<<"$SEA_VCAN_SCENARIOS"
	mkdir -p "$WORK/scenarios"
	"$BIN/sea-scenario" --bus vcan0 --root . \
		--table "$OUT/scenarios-vcan0.md" --table2 "$OUT/table2-vcan0.md" \
		--record-dir "$WORK/scenarios" "${files[@]}" >"$WORK/scenarios.out" 2>&1 || rc=$?
	cat "$WORK/scenarios.out"
	if [[ $rc == 0 ]]; then
		pass "scenarios on vcan0 (${#files[@]}): all bounds met; Table 2 in $OUT/table2-vcan0.md"
	else
		fail "scenarios on vcan0: sea-scenario exited $rc (see $WORK/scenarios.out)"
	fi
}

# --- 2./3. two processes, decoded, twice ----------------------------------------------
# binary_run N [CANDUMP]: fresh vcan-sim + sea-driver; run$N.{csv,json}.
binary_run() {
	local n=$1 dump=${2:-} rc=0
	[[ -z $dump ]] || start_candump "$SHM/bus.log" || return 1
	start_sim "$WORK/sim$n.out" --rig "$GUEST_RIG" --motion chirp:0:6:1.0 || return 1
	run_driver "run$n" --rig "$GUEST_RIG" --controller "$CONTROLLER" --enable --lockstep --duration 2 \
		--record "$WORK/run$n.csv" --summary "$WORK/run$n.json" || rc=$?
	stop "$SIM" || echo "vcan-sim exited $?" >&2
	if [[ -n $dump ]]; then
		stop_candump "$SHM/bus.log" || true
		cp "$SHM/bus.log" "$WORK/bus.log"
	fi
	return $rc
}

check_decoded_run() {
	local rc=0
	binary_run 1 candump || rc=$?
	if [[ $rc != 0 ]]; then
		fail "sea-driver + vcan-sim as processes: driver exited $rc: $(tail -n 3 "$WORK/run1.err")"
		return
	fi
	pass "sea-driver + vcan-sim as processes: driver exited 0 ($(grep -c ' 080#' "$WORK/bus.log") SYNCs on the bus)"
	rc=0
	"$PY" tests/vcan/decode_candump.py "$WORK/bus.log" --summary "$WORK/run1.json" \
		--record "$WORK/run1.csv" --zd 0.6 --after-marker "$MARK_START" --end-marker "$MARK_END" \
		| tee "$WORK/decode.out" || rc=$?
	if [[ $rc == 0 ]]; then
		pass "independent decode of the candump log: $(sed -n 's/^decode: max_abs_e_nm /max |e| (Nm) /p' "$WORK/decode.out")"
	else
		fail "independent decode of the candump log ($(grep -c FAIL "$WORK/decode.out") checks failed)"
	fi
}

# behaviour CSV: columns 1-13 of a recording with FLAG_LATE (bit 0 of flags) cleared.
behaviour() {
	awk -F, -v OFS=, 'NR == 1 { print; next } { $13 = $13 - $13 % 2; NF = 13; print }' "$1"
}

check_determinism() {
	local rc=0 f
	binary_run 2 || rc=$?
	if [[ $rc != 0 ]]; then
		fail "determinism: second run's driver exited $rc: $(tail -n 3 "$WORK/run2.err")"
		return
	fi
	# Columns 14-15 (late_us, cycle_us) are wall-clock timing, and so is bit 0 of the
	# flags (FLAG_LATE: the cycle woke after its wall-clock deadline, set even in
	# lockstep); everything else, including the missing-TPDO and saturation flags, must
	# be identical.
	if cmp -s <(behaviour "$WORK/run1.csv") <(behaviour "$WORK/run2.csv"); then
		pass "determinism: run2.csv = run1.csv in columns 1-12 and flags & ~FLAG_LATE ($(($(wc -l <"$WORK/run1.csv") - 1)) records)"
	else
		fail "determinism: run1.csv and run2.csv differ: $(diff <(behaviour "$WORK/run1.csv") <(behaviour "$WORK/run2.csv") | head -n 4 | tr '\n' ' ')"
	fi
	# For the record: how many rows differ only in the timing bit.
	echo "acceptance: note: $(diff <(cut -d, -f1-13 "$WORK/run1.csv") <(cut -d, -f1-13 "$WORK/run2.csv") | grep -c '^<' || true) rows differ in columns 1-13 (FLAG_LATE only)"
	# The counts of a clean end are in the sidecar beside the CSV, which holds only data;
	# it opens with them, then the times and the run (controller digests, rate).
	for f in run1 run2; do
		local end rows
		end=$(cat "$WORK/$f.end.json" 2>/dev/null || echo missing)
		rows=$(($(wc -l <"$WORK/$f.csv") - 1))
		if [[ $end == "{\"records\":$rows,\"lost\":0,\"stopped_by\":null,"*'"sha256":"'* ]]; then
			pass "$f.end.json: $(cut -c1-60 <<<"$end")..., as many as the CSV's $rows rows, digests in"
		else
			fail "$f.end.json says '$end' (want {\"records\":$rows,\"lost\":0,\"stopped_by\":null,... with the run's digests)"
		fi
	done
}

# --- 4. refusals --------------------------------------------------------------------
# expect_refusal WHAT NAME WANT_RC PATTERN... -- DRIVER_ARGS: the driver must exit
# WANT_RC and its stderr contain every PATTERN (fixed strings).
expect_refusal() {
	local what=$1 name=$2 want=$3 rc=0 pats=() p missing=''
	shift 3
	while [[ $1 != -- ]]; do
		pats+=("$1")
		shift
	done
	shift
	run_driver "$name" "$@" || rc=$?
	for p in "${pats[@]}"; do grep -qF -- "$p" "$WORK/$name.err" || missing+=" '$p'"; done
	if [[ $rc == "$want" && -z $missing ]]; then
		pass "$what: exit $rc, $(grep -m1 'error' "$WORK/$name.err" | cut -c1-160)"
	else
		fail "$what: exit $rc (want $want), stderr lacks$missing: $(tail -n 2 "$WORK/$name.err")"
	fi
}

check_refusals() {
	local rc=0
	# Nobody on the bus: the bring-up must give up and say which boot-up is missing.
	expect_refusal "no simulator on the bus" noboot 1 "no boot-up" "node 1" -- \
		--controller "$CONTROLLER" --enable --boot-timeout-ms 1500

	# A rig that relies on only 0.01 N s/m of hand damping: the tuned 0.6 Ks controller
	# needs 0.026 at 1 kHz, so it must be refused before the bus is touched...
	{
		echo 'min_env_damping = 0.01   # N s/m: less than the 0.026 the controller needs'
		tail -n +2 "$GUEST_RIG"
	} >"$WORK/rig-strict.toml"
	expect_refusal "controller needing more damping than the rig's min_env_damping" strict 2 \
		"min_env_damping" "$CONTROLLER" -- \
		--controller "$CONTROLLER" --rig "$WORK/rig-strict.toml" --enable --duration 0.2
	# ...and run when the operator says it is a simulation study.
	start_sim "$WORK/sim-nonpassive.out" --rig "$GUEST_RIG" || return 1
	# (On the plant family it needs up to 0.999: --allow-nonrobust too.)
	run_driver nonpassive --controller "$CONTROLLER" --rig "$WORK/rig-strict.toml" \
		--allow-nonpassive --allow-nonrobust --enable --lockstep --duration 0.2 || rc=$?
	stop "$SIM" || true
	if [[ $rc == 0 ]]; then
		pass "--allow-nonpassive runs it: exit 0, drive at the end: $(sed -n 's/^Drive at the end: //p' "$WORK/nonpassive.out")"
	else
		fail "--allow-nonpassive: driver exited $rc: $(tail -n 2 "$WORK/nonpassive.err")"
	fi

	# A controller file with a key the driver does not know must be refused by name.
	{
		echo 'gain_fudge = 2.0   # not a controller key'
		cat "$CONTROLLER"
	} >"$WORK/unknown-key.toml"
	expect_refusal "controller file with an unknown key" unknownkey 2 \
		"$WORK/unknown-key.toml" "gain_fudge" -- \
		--controller "$WORK/unknown-key.toml" --enable --duration 0.2
}

# --- 5. third-party CANopen stack ---------------------------------------------------
check_canopen_peer() {
	local rc=0
	start_sim "$WORK/sim-peer.out" || return 1
	"$PY" tests/vcan/canopen_peer.py --channel vcan0 --eds-dir vcan-sim/eds |
		tee "$WORK/canopen-peer.out" || rc=$?
	stop "$SIM" || true
	if [[ $rc == 0 ]]; then
		pass "python canopen against vcan-sim: NMT, SDO upload/download, abort 0x06010002"
	else
		fail "python canopen against vcan-sim ($(grep -c FAIL "$WORK/canopen-peer.out") checks failed; $PY)"
	fi
}

# --- 6. the driver dies: the drive stops by itself ------------------------------------
# SIGKILL leaves the driver no chance to stop the motor: the drive must, by its RPDO
# deadline (0x1400:05, and the simulator's vendor 0x2000) or its consumer heartbeat,
# reacting as the driver configured it: 0x6007 = 3 quick stop, 0x605A = 2 then Switch on
# disabled. A lockstep run writes 5 s there (the guest's stalls must not trip it); the
# 20 ms of real time is tested on the in-memory bus (vcan-sim's watchdog tests).
check_driver_killed() {
	local rc=0 t_kill t_emcy
	start_candump "$SHM/kill.log" || return 1
	start_sim "$WORK/sim-kill.out" --rig "$GUEST_RIG" --motion sine:1:0.5 || return 1
	"$BIN/sea-driver" --can vcan0 --no-socket --rig "$GUEST_RIG" --controller "$CONTROLLER" \
		--enable --lockstep --record "$WORK/killed.csv" >"$WORK/killed.out" 2>"$WORK/killed.err" &
	local driver=$!
	BG+=("$driver")
	wait_for "$WORK/killed.csv" ",running," "$driver" || {
		fail "driver killed: it never rendered ($(tail -n 2 "$WORK/killed.err"))"
		return
	}
	sleep 1
	kill -KILL "$driver"
	wait "$driver" 2>/dev/null || true
	forget "$driver"
	# The drive's EMCY on the bus (0x8250 RPDO timeout or 0x8130 heartbeat consumer,
	# whichever of its watchdogs trips first), then its fault in the sim's summary.
	wait_for "$SHM/kill.log" " 081#\(5082\|3081\)" "$SIM" || true
	stop "$SIM" || true
	stop_candump "$SHM/kill.log" || true
	cp "$SHM/kill.log" "$WORK/kill.log"
	t_kill=$(awk '$3 ~ /^201#/ { t = substr($1, 2, length($1) - 2) } END { print t }' "$WORK/kill.log")
	t_emcy=$(awk '$3 ~ /^081#(5082|3081)/ { print substr($1, 2, length($1) - 2); exit }' "$WORK/kill.log")
	local code
	code=$(awk '$3 ~ /^081#(5082|3081)/ { print "0x" substr($3, 7, 2) substr($3, 5, 2); exit }' "$WORK/kill.log")
	if [[ -z $t_emcy ]]; then
		fail "driver killed: no EMCY 0x8250/0x8130 from the drive ($(tail -n 3 "$WORK/sim-kill.out"))"
	elif ! grep -Eiq "drive (switch on disabled|fault)" "$WORK/sim-kill.out"; then
		fail "driver killed: EMCY seen but the drive did not end stopped (switch on disabled after its quick stop, or fault): $(tail -n 5 "$WORK/sim-kill.out")"
	else
		pass "driver killed (SIGKILL): the drive stopped by itself, EMCY $code $(awk -v a="$t_kill" -v b="$t_emcy" 'BEGIN { printf "%.0f", (b - a) * 1000 }') ms after the last RPDO (watchdogs at 5000 ms in lockstep)"
	fi
	# The recording is readable up to its last flush: a header, whole lines, and no
	# sidecar (only a clean end writes one).
	local fields bad
	fields=$(head -n 1 "$WORK/killed.csv" | awk -F, '{ print NF }')
	bad=$(awk -F, -v n="$fields" 'NR > 1 && NF != n' "$WORK/killed.csv" | wc -l)
	if [[ $bad == 0 ]] && [[ ! -e $WORK/killed.end.json ]] && (($(wc -l <"$WORK/killed.csv") > 10)); then
		pass "driver killed: recording readable, $(($(wc -l <"$WORK/killed.csv") - 1)) whole records, no end sidecar"
	else
		fail "driver killed: recording has $bad malformed lines (or an end sidecar, or is empty)"
	fi
}

# --- 7. a fault injected on the real bus -------------------------------------------
# vcan-sim's control socket makes the drive send an EMCY mid-run: the driver must stop
# the actuator, name the cause, exit 1, and leave the drive disabled.
check_injected_fault() {
	local rc=0
	start_sim "$WORK/sim-fault.out" --rig "$GUEST_RIG" --control "$SHM/sim.sock" || return 1
	run_driver fault --rig "$GUEST_RIG" --controller "$CONTROLLER" --enable --lockstep --duration 5 \
		--summary "$WORK/fault.json" &
	local driver=$!
	BG+=("$driver")
	for _ in $(seq 1 600); do
		[[ -S $SHM/sim.sock ]] && "$PY" - "$SHM/sim.sock" <<'PY' && break
import socket, sys
s = socket.socket(socket.AF_UNIX)
s.connect(sys.argv[1])
s.sendall(b"emcy drive 0x2310 @sync:1500\n")
sys.exit(0 if s.makefile().readline().startswith("ok") else 1)
PY
		sleep 0.1
	done
	wait "$driver" || rc=$?
	forget "$driver"
	stop "$SIM" || true
	if [[ $rc == 1 ]] && grep -q "EMCY 0x2310" "$WORK/fault.err" &&
		grep -q '"final_drive_state": "switch_on_disabled"' "$WORK/fault.json"; then
		pass "injected EMCY 0x2310 on vcan0: driver stopped the actuator, exit 1, drive switch on disabled"
	else
		fail "injected EMCY: exit $rc, $(grep -m1 FAULT "$WORK/fault.err"), $(grep final_drive_state "$WORK/fault.json")"
	fi
}

# --- 8. soak (short form) --------------------------------------------------------------
# 20 s of rendering (SEA_SOAK_S to change) through the two binaries: every cycle
# recorded, nothing lost, no fault, and the driver's memory flat after warm-up.
check_soak() {
	local secs=${SEA_SOAK_S:-20} rc=0 rss0 rss1
	start_sim "$WORK/sim-soak.out" --rig "$GUEST_RIG" --motion sine:1.5:0.8 || return 1
	"$BIN/sea-driver" --can vcan0 --no-socket --rig "$GUEST_RIG" --controller "$CONTROLLER" \
		--enable --lockstep --duration "$secs" --record "$WORK/soak.csv" \
		--summary "$WORK/soak.json" >"$WORK/soak.out" 2>"$WORK/soak.err" &
	local driver=$!
	BG+=("$driver")
	wait_for "$WORK/soak.csv" ",running," "$driver" || true
	# Warm-up: a quarter of the run (thread arenas and buffers fill first).
	sleep "$((secs / 4 + 1))"
	rss0=$(awk '/VmRSS/ { print $2 }' "/proc/$driver/status" 2>/dev/null || echo 0)
	rss1=$rss0
	while kill -0 "$driver" 2>/dev/null; do
		rss1=$(awk '/VmRSS/ { print $2 }' "/proc/$driver/status" 2>/dev/null || echo "$rss1")
		sleep 1
	done
	wait "$driver" || rc=$?
	forget "$driver"
	stop "$SIM" || true
	local records cycles
	# Data lines: all but the header; the clean end's counts are in the sidecar.
	records=$(($(wc -l <"$WORK/soak.csv") - 1))
	cycles=$(sed -n 's/^{"records":\([0-9]*\),"lost":0,"stopped_by":null,.*$/\1/p' "$WORK/soak.end.json" 2>/dev/null || true)
	# 8 MB of allocator slack, as the in-memory soak allows: the short form shows a
	# steady process, the full one (SEA_SOAK_S=600) would show a per-cycle leak.
	if [[ $rc == 0 && -n $cycles && $records == "$cycles" ]] && ((rss1 <= rss0 + 8192)); then
		pass "soak ${secs} s on vcan0: $cycles records, 0 lost, no fault, driver RSS ${rss0} -> ${rss1} kB"
	else
		fail "soak: exit $rc, records $records, sidecar records ${cycles:-none}, RSS ${rss0} -> ${rss1} kB"
	fi
}

# --- 9. a standard drive on a third-party stack --------------------------------------
# A CiA 402 drive and a CiA 406 encoder on python canopen (tests/vcan/canopen_drive.py,
# its own EDS files in tests/vcan/py-eds/: standard objects only, no 0x2000, no RPDO
# event timer 0x1400:05). sea-driver runs in lockstep: python in this guest answers a
# SYNC in milliseconds, not within the 0.7 of a 1 ms period that real time allows, so
# real time would end in a missing-TPDO fault that says nothing about the bring-up;
# lockstep waits for each SYNC's TPDOs (the drive steps its motor one period per SYNC,
# as vcan-sim does) and keeps the heartbeat, EMCY and state supervision on.
# start_pydrive NAME: the peer in the background, returns once both nodes listen. Sets PYDRIVE.
start_pydrive() {
	local name=$1
	rm -f "$SHM/$name.ready"
	"$PY" tests/vcan/canopen_drive.py --channel vcan0 --motion sine:0.5:0.3 \
		--ready-file "$SHM/$name.ready" --status "$WORK/$name.peer.json" >"$WORK/$name.peer.out" 2>&1 &
	PYDRIVE=$!
	BG+=("$PYDRIVE")
	for _ in $(seq 1 600); do
		[[ -e $SHM/$name.ready ]] && return 0
		kill -0 "$PYDRIVE" 2>/dev/null || break
		sleep 0.1
	done
	echo "canopen_drive.py did not start: $(tail -n 3 "$WORK/$name.peer.out")" >&2
	return 1
}

check_python_drive() {
	local rig=$WORK/rig-pydrive.toml rc=0 watchdog=()
	{
		echo '# the python canopen drive: a standard CiA 402 drive, slow guest'
		echo '[bus]'
		echo 'heartbeat_timeout_periods = 30'
		# A driver that still writes the simulator's vendor RPDO timeout 0x2000 at
		# start-up (before the standard bring-up) does not when the rig sets it to 0;
		# a standard drive has no such object.
		if grep -q 'od::RPDO_TIMEOUT_MS' driver/src/bringup.rs; then
			echo '[drive]'
			echo 'rpdo_timeout_ms = 0'
		fi
	} >"$rig"
	# The driver refuses a rig without the RPDO deadline unless told (the consumer
	# heartbeat still watches it).
	grep -q '^rpdo_timeout_ms = 0' "$rig" && watchdog=(--allow-disabled-watchdog)
	echo "acceptance: note: rig for the python drive: $(grep -v '^#' "$rig" | tr '\n' ' ')"

	# The peer itself, against a python canopen master on python-can's virtual bus: a
	# PDO layout other than its default, CiA 301's refusals, CiA 402, 0x1016.
	"$PY" tests/vcan/canopen_drive_test.py | tee "$WORK/pydrive-selftest.out" || rc=$?
	if [[ $rc == 0 ]]; then
		pass "python canopen drive's self-test: $(grep -c PASS "$WORK/pydrive-selftest.out") checks (another PDO layout, CiA 301 aborts, CiA 402, consumer heartbeat)"
	else
		fail "python canopen drive's self-test: $(grep -c FAIL "$WORK/pydrive-selftest.out") check(s) failed"
	fi
	rc=0

	# Run 1: bring-up, enable, 1.5 s of loop time (1500 cycles), stop with the drive disabled.
	start_candump "$SHM/pydrive1.log" || return 1
	start_pydrive pydrive1 || return 1
	run_driver pydrive1 --rig "$rig" "${watchdog[@]}" --controller "$CONTROLLER" --enable --lockstep --duration 1.5 \
		--record "$WORK/pydrive1.csv" --summary "$WORK/pydrive1.json" || rc=$?
	stop "$PYDRIVE" || true
	stop_candump "$SHM/pydrive1.log" || true
	cp "$SHM/pydrive1.log" "$WORK/pydrive1.log"
	if [[ $rc == 0 ]] && grep -q '"final_drive_state": "switch_on_disabled"' "$WORK/pydrive1.json"; then
		pass "python canopen drive: sea-driver brought it up and ran, exit 0, drive switch on disabled at the end ($(($(wc -l <"$WORK/pydrive1.csv") - 1)) records)"
	else
		fail "python canopen drive: driver exited $rc: $(grep -m2 -i 'error\|fault' "$WORK/pydrive1.err" | tr '\n' ' ')$(tail -n 2 "$WORK/pydrive1.peer.out")"
	fi
	rc=0
	"$PY" tests/vcan/check_drive_log.py "$WORK/pydrive1.log" --expect run --min-cycles 1000 |
		tee "$WORK/pydrive1.check" || rc=$?
	if [[ $rc == 0 ]]; then
		pass "python canopen drive on the bus: $(grep -m1 'complete cycles' "$WORK/pydrive1.check" | sed 's/^drive-log: PASS: //')"
	else
		fail "python canopen drive on the bus: $(grep -c FAIL "$WORK/pydrive1.check") check(s) of the candump log failed"
	fi

	# Run 2: the drive's heartbeat stops mid-run (SIGUSR1 to the peer): the driver must
	# fault on it and stop commanding (quick stop, disable; no more enable operation).
	rc=0
	start_candump "$SHM/pydrive2.log" || return 1
	start_pydrive pydrive2 || return 1
	run_driver pydrive2 --rig "$rig" "${watchdog[@]}" --controller "$CONTROLLER" --enable --lockstep --duration 120 \
		--record "$WORK/pydrive2.csv" --summary "$WORK/pydrive2.json" &
	local driver=$!
	BG+=("$driver")
	# 300 cycles rendered, then silence the drive's heartbeat (its process data go on).
	local n
	for _ in $(seq 1 1200); do
		n=$(grep -c ',running,' "$WORK/pydrive2.csv" 2>/dev/null) || true
		((${n:-0} >= 300)) && break
		kill -0 "$driver" 2>/dev/null || break
		sleep 0.1
	done
	kill -USR1 "$PYDRIVE"
	wait "$driver" || rc=$?
	forget "$driver"
	stop "$PYDRIVE" || true
	stop_candump "$SHM/pydrive2.log" || true
	cp "$SHM/pydrive2.log" "$WORK/pydrive2.log"
	if [[ $rc == 1 ]] && grep -q "heartbeat of node 1 timed out" "$WORK/pydrive2.json"; then
		pass "python canopen drive's heartbeat stopped: driver faulted on it (heartbeat of node 1 timed out), exit 1, drive $(sed -n 's/.*"final_drive_state": "\([a-z_]*\)".*/\1/p' "$WORK/pydrive2.json")"
	else
		fail "python canopen drive's heartbeat stopped: driver exited $rc (want 1), faults: $(grep -A3 '"faults"' "$WORK/pydrive2.json" 2>/dev/null | tr -s ' \n' ' ')"
	fi
	rc=0
	"$PY" tests/vcan/check_drive_log.py "$WORK/pydrive2.log" --expect heartbeat-loss |
		tee "$WORK/pydrive2.check" || rc=$?
	if [[ $rc == 0 ]]; then
		pass "python canopen drive's heartbeat stopped: on the bus the master stopped commanding (no enable operation after the quick stop)"
	else
		fail "python canopen drive's heartbeat stopped: $(grep -c FAIL "$WORK/pydrive2.check") check(s) of the candump log failed"
	fi

	# Run 3: the master dies (SIGKILL): the drive's consumer heartbeat 0x1016 (5 s in
	# lockstep) must trip, with EMCY 0x8130, and take it out of Operation enabled.
	start_candump "$SHM/pydrive3.log" || return 1
	start_pydrive pydrive3 || return 1
	"$BIN/sea-driver" --can vcan0 --no-socket --rig "$rig" "${watchdog[@]}" --controller "$CONTROLLER" --enable --lockstep \
		--record "$WORK/pydrive3.csv" >"$WORK/pydrive3.out" 2>"$WORK/pydrive3.err" &
	driver=$!
	BG+=("$driver")
	wait_for "$WORK/pydrive3.csv" ",running," "$driver" || true
	kill -KILL "$driver"
	wait "$driver" 2>/dev/null || true
	forget "$driver"
	wait_for "$SHM/pydrive3.log" " 081#3081" "$PYDRIVE" || true
	wait_for "$WORK/pydrive3.peer.out" "heartbeat of node 127 overdue" "$PYDRIVE" || true
	stop "$PYDRIVE" || true
	stop_candump "$SHM/pydrive3.log" || true
	cp "$SHM/pydrive3.log" "$WORK/pydrive3.log"
	local left
	left=$(sed -n 's/.*operation_enabled -> \([a-z_]*\) (heartbeat of node 127 overdue.*/\1/p' "$WORK/pydrive3.peer.out" | head -n 1)
	if grep -q " 081#3081" "$WORK/pydrive3.log" && [[ -n $left ]]; then
		pass "sea-driver killed: the python canopen drive's consumer heartbeat tripped, EMCY 0x8130, operation enabled -> $left"
	else
		fail "sea-driver killed: no EMCY 0x8130 / no reaction of the python drive: $(grep -i 'heartbeat\|EMCY' "$WORK/pydrive3.peer.out" | head -n 3 | tr '\n' ' ')"
	fi
}

# --- 10. real time --------------------------------------------------------------------
# The receive itself (sea-canopen's vcan0 tests, built on the host by tests/vcan/run:
# a 300 us wait on an idle bus, a frame 200 us into a wait, skipped frames, own frames
# in bus order), then vcan-sim and sea-driver as processes in real time at 1 kHz for
# 6 s of rendering, with candump. The bus's order must agree with the recording: a
# cycle recorded fresh has its SYNC's three TPDOs before its RPDO1 in candump's log;
# and of the cycles whose three TPDOs were on the bus within the loop's input deadline
# (700 us after their SYNC), at least 90 % must be recorded fresh (the loop waited for
# inputs that were there).
# This guest cannot keep 1 kHz (wake-ups ms late, whole periods skipped), so the rig
# gives what only judges the host more room: heartbeats 30 periods, the missing-TPDO
# patience 200 ms, the drive's RPDO and heartbeat watchdogs 500/1000 ms, and the
# late-cycle streak is not a fault; what is judged is which SYNC the inputs answer.
# The share of fresh cycles of all is reported, not judged: it is how fast the host
# lets the emulated guest's simulator answer, not the loop (86.9-94.4 % on an idle host,
# 80-86 % with other builds beside it, 54-75 % on a slower day; BENCHMARKS.md). Of the
# cycles answered in time, that day's run recorded 99.1 % fresh; a loop that does not
# wait for its SYNC's answer (as before the SYNC echo) computes almost none of them from
# it: stale in its recording, or, where it claims them, caught by the order check.
check_realtime() {
	local rc=0 bin
	bin=$(ls -t target/release/deps/socketcan_vcan0-* 2>/dev/null | grep -v '\.d$' | head -n 1)
	if [[ -z $bin ]]; then
		fail "realtime: the receive tests are not built (cargo test --release -p sea-canopen --features vcan-tests --no-run)"
	else
		"$bin" --test-threads=1 --nocapture >"$WORK/receive.out" 2>&1 || rc=$?
		if [[ $rc == 0 ]]; then
			pass "SocketCAN receive on vcan0: $(grep -c '\.\.\. .*ok$\|^ok$' "$WORK/receive.out") tests; $(grep -o '300 us wait.*' "$WORK/receive.out")"
		else
			fail "SocketCAN receive on vcan0: $(grep -E 'panicked|FAILED' "$WORK/receive.out" | head -n 2 | tr '\n' ' ')"
		fi
	fi
	local rig=$WORK/rig-realtime.toml
	printf '# slow qemu guest, real time: see check_realtime\n[bus]\nheartbeat_timeout_periods = 30\nmissing_tpdo_ms = 200\n[drive]\nrpdo_timeout_ms = 500\nheartbeat_consumer_ms = 1000\n' >"$rig"
	start_candump "$SHM/rt.log" || return 1
	start_sim "$WORK/sim-rt.out" --rig "$rig" --motion sine:1:0.5 || return 1
	rc=0
	run_driver realtime --rig "$rig" --controller "$CONTROLLER" --enable --duration 6 \
		--late-streak-limit 4000000000 --record "$WORK/realtime.csv" --summary "$WORK/realtime.json" || rc=$?
	stop "$SIM" || true
	stop_candump "$SHM/rt.log" || true
	cp "$SHM/rt.log" "$WORK/realtime-bus.log"
	grep -E 'lateness|wake to|TPDOs in|late cycles|fresh|stalls' "$WORK/realtime.out" | sed 's/^ */acceptance: realtime: /'
	if [[ $rc == 0 ]]; then
		pass "real-time run at 1 kHz on vcan0: exit 0, no fault, $(grep -o 'fresh cycles.*' "$WORK/realtime.out")"
	else
		fail "real-time run at 1 kHz on vcan0: driver exited $rc: $(grep -m1 FAULT "$WORK/realtime.err") $(tail -n 1 "$WORK/realtime.err")"
	fi
	rc=0
	"$PY" tests/vcan/check_sync_order.py "$WORK/realtime-bus.log" "$WORK/realtime.csv" \
		--min-fresh "${SEA_RT_MIN_FRESH:-0}" >"$WORK/realtime-order.out" 2>&1 || rc=$?
	sed 's/^/acceptance: /' "$WORK/realtime-order.out"
	if [[ $rc == 0 ]]; then
		pass "real-time run: candump agrees, $(grep -o 'RPDO1 after all three.*' "$WORK/realtime-order.out")"
	else
		fail "real-time run against candump: $(grep FAIL "$WORK/realtime-order.out" | tr '\n' ' ')"
	fi
	# The in-time judgement can fail: the same run with every cycle marked as missing a
	# TPDO (a loop that never waited for its SYNC's answer) must be refused by it.
	"$PY" - "$WORK/realtime.csv" "$WORK/realtime-nowait.csv" <<-'EOF'
		import csv, sys
		rows = list(csv.DictReader(open(sys.argv[1])))
		for r in rows:
		    r["flags"] = str(int(r["flags"]) | 2)
		w = csv.DictWriter(open(sys.argv[2], "w", newline=""), fieldnames=list(rows[0]))
		w.writeheader()
		w.writerows(rows)
	EOF
	rc=0
	"$PY" tests/vcan/check_sync_order.py "$WORK/realtime-bus.log" "$WORK/realtime-nowait.csv" \
		>"$WORK/realtime-nowait.out" 2>&1 || rc=$?
	if [[ $rc == 1 ]] && grep -q 'answered in time are fresh' "$WORK/realtime-nowait.out"; then
		pass "real-time check refuses the same run marked as never waiting: $(grep -o 'recorded fresh 0 of them.*' "$WORK/realtime-nowait.out")"
	else
		fail "real-time check did not refuse the run marked as never waiting (exit $rc): $(tail -n 2 "$WORK/realtime-nowait.out" | tr '\n' ' ')"
	fi
}

for t in "1 check_scenarios" "2 check_decoded_run" "3 check_determinism" \
	"4 check_refusals" "5 check_canopen_peer" "6 check_driver_killed" \
	"7 check_injected_fault" "8 check_soak" "9 check_python_drive" "10 check_realtime"; do
	read -r n fn <<<"$t"
	[[ -z ${SEA_VCAN_ONLY:-} || " $SEA_VCAN_ONLY " == *" $n "* ]] || continue
	echo "== acceptance $n: $fn"
	# A helper that cannot even start (sim, candump) fails the check, not the script.
	"$fn" || fail "$fn could not run (status $?)"
done

echo "== acceptance: $((${#FAILED[@]})) failure(s)"
for f in "${FAILED[@]}"; do echo "acceptance: failed: $f"; done
((${#FAILED[@]} == 0))

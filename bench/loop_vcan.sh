#!/usr/bin/env bash
# The driver-loop benchmark's vcan0 part, run inside the qemu guest by bench/run-loop
# (through tests/vcan/in-vm; the release binaries and target/loop-bench/matrices.json are
# built on the host first). Against the real vcan-sim binary on vcan0, both as fast as
# the bus answers (vcan-sim SYNC-locked):
#   - the python-can loop (bench/loop_peer_python.py socketcan), NP measured cycles,
#     timed inside the script;
#   - sea-driver --lockstep --unpaced, two runs of D1 and D2 s of rendering (1 kHz loop
#     time, so 1000 D cycles); its rate is the difference of cycles over the difference
#     of process wall times, so start-up (controller check, NMT, SDO) cancels.
# Repeated SEA_BENCH_VCAN_RUNS times (default 3), interleaved. Prints one line per run:
#   python {json}  |  driver D WALL_S CYCLES
# Environment: SEA_PYTHON (the interpreter with python-can; tests/vcan/run explains why
# the pyenv shim is not used in the guest), SEA_BENCH_VCAN_RUNS, SEA_BENCH_VCAN_NP,
# SEA_BENCH_VCAN_D1, SEA_BENCH_VCAN_D2.
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=target/release
OUT=target/loop-bench/vcan
PY=${SEA_PYTHON:-$(command -v python3)}
RUNS=${SEA_BENCH_VCAN_RUNS:-3}
NP=${SEA_BENCH_VCAN_NP:-3000}
D1=${SEA_BENCH_VCAN_D1:-1}
D2=${SEA_BENCH_VCAN_D2:-6}
CONTROLLER=controllers/tuned-order3-0.6.toml
mkdir -p "$OUT"
# The slow guest has heartbeat gaps of hundreds of ms: allow 100 periods (10 s).
RIG=$OUT/rig-guest.toml
printf '# slow qemu guest: tolerate long heartbeat gaps\n[bus]\nheartbeat_timeout_periods = 100\n' >"$RIG"

SIM=''
cleanup() { [[ -n $SIM ]] && kill -INT "$SIM" 2>/dev/null && wait "$SIM" 2>/dev/null; true; }
trap cleanup EXIT
start_sim() {
	"$BIN/vcan-sim" --can vcan0 --lockstep --rig "$RIG" --motion sine:1:0.5 >"$OUT/sim.log" 2>&1 &
	SIM=$!
	for _ in $(seq 1 600); do
		grep -q "SYNC-locked" "$OUT/sim.log" 2>/dev/null && return 0
		sleep 0.1
	done
	echo "vcan-sim did not start: $(cat "$OUT/sim.log")" >&2
	return 1
}
stop_sim() {
	kill -INT "$SIM" 2>/dev/null || true
	wait "$SIM" || true
	SIM=''
}
driver() { # driver D: one run of D s; prints "driver D WALL_S CYCLES"
	local t0 t1
	start_sim
	t0=$(date +%s.%N)
	"$BIN/sea-driver" --can vcan0 --controller "$CONTROLLER" --rig "$RIG" --enable \
		--lockstep --unpaced --duration "$1" --no-socket --quiet \
		--summary "$OUT/driver-$1.json" >"$OUT/driver-$1.out" 2>&1 || {
		echo "sea-driver failed: $(tail -n 5 "$OUT/driver-$1.out")" >&2
		return 1
	}
	t1=$(date +%s.%N)
	stop_sim
	echo "driver $1 $(echo "$t1 - $t0" | bc) $(sed -n 's/^  "cycles": \([0-9]*\),/\1/p' "$OUT/driver-$1.json")"
}

for _ in $(seq 1 "$RUNS"); do
	start_sim
	echo "python $("$PY" bench/loop_peer_python.py socketcan --channel vcan0 \
		--matrices target/loop-bench/matrices.json --cycles "$NP")"
	stop_sim
	driver "$D1"
	driver "$D2"
done

#!/usr/bin/env python3
"""Prints the Markdown table of `bench/run-freqresp`: criterion's medians for
`synth/benches/freqresp.rs` next to python-control's (from
`bench/python_control_freqresp.py`), their ratio, and the peaks both computed.

Only criterion estimates written after `--since` (seconds since the epoch) are used, so
a stale figure from an earlier run is never paired with this run's Python figure.
Standard library only.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

TARGET_RATIO = 50.0

BENCHES = [
    ("freqresp_10k_siso", "phi_h -> tau_h, 10k freqs"),
    ("freqresp_10k_mimo", "3x3 loop, 10k freqs"),
    ("peak_passivity", "(Zbar-1)/(Zbar+1), all w"),
    ("peak_e", "W_e phi_h -> e, <= 6 Hz"),
    ("peak_u", "phi_h -> u, <= 6 Hz"),
    ("peak_d", "d -> tau_h, all w"),
    ("peak_du", "d -> u, all w"),
    ("peak_n", "n -> tau_h, >= 20 Hz"),
    ("peak_nu", "n -> u, >= 20 Hz"),
    ("analyze_full", "analysis::analyze (incl. 10 s chirp sim)"),
]

METHODS = [
    ("numpy", "no slycot: numpy solve per freq", "grid max, no slycot"),
    ("slycot", "slycot tb05ad", "grid max, slycot tb05ad"),
    ("linfnorm", None, "ct.linfnorm (slycot ab13dd)"),
]


def rust_median_s(criterion: Path, bench: str, since: float):
    f = criterion / bench / "new" / "estimates.json"
    if not f.is_file() or f.stat().st_mtime < since:
        return None
    return json.loads(f.read_text())["median"]["point_estimate"] * 1e-9


def fmt_time(t):
    if t is None:
        return "—"
    if t >= 1.0:
        return f"{t:.3g} s"
    if t >= 1e-3:
        return f"{t * 1e3:.3g} ms"
    return f"{t * 1e6:.3g} µs"


def fmt_ratio(r):
    return f"{r:.0f}x" if r >= 100 else f"{r:.1f}x" if r >= 1 else f"{r:.2f}x"


def fmt_peak(gain, w_rad_s):
    if gain is None:
        return "—"
    where = "inf" if w_rad_s is None or math.isinf(w_rad_s) else f"{w_rad_s / (2 * math.pi):.5g} Hz"
    return f"{gain:.12g} @ {where}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--criterion", type=Path, required=True, help="criterion output dir")
    ap.add_argument("--python", type=Path, required=True, help="JSON of the Python script")
    ap.add_argument("--reference", type=Path, required=True, help="JSON of the Rust bench")
    ap.add_argument("--since", type=float, default=0.0)
    args = ap.parse_args()

    py = json.loads(args.python.read_text())
    ref = json.loads(args.reference.read_text())
    timings = py["timings_s"]
    check = py.get("check", {})

    head = (
        "| benchmark | what | Rust median | python-control method | python-control median "
        "| ratio python/Rust | Rust peak (exact) | python-control peak |"
    )
    lines = [head, "|" + "---|" * 8]
    worst = {}
    for bench, what in BENCHES:
        rust = rust_median_s(args.criterion, bench, args.since)
        spec = bench.removeprefix("peak_") if bench.startswith("peak_") else None
        rust_peak = "—"
        if spec:
            r = ref["specs"][spec]
            rust_peak = fmt_peak(r["peak"], r["peak_w_rad_s"])
        rows = 0
        for mode, fr_label, peak_label in METHODS:
            t = timings.get(mode, {}).get(bench)
            if t is None:
                continue
            label = fr_label if bench.startswith("freqresp") else peak_label
            if spec:
                p = py["peaks"][spec][mode if mode == "linfnorm" else f"grid_{mode}"]
                py_peak = fmt_peak(p["gain"], p["w_rad_s"])
            elif "mimo_max_rel_err" in check:
                py_peak = f"max rel. diff to Rust {check['mimo_max_rel_err']:.1e} (10 freqs)"
            else:
                py_peak = "—"
            ratio = t / rust if rust else None
            ratio_s = "—" if ratio is None else fmt_ratio(ratio)
            if ratio is not None:
                worst[(bench, label)] = ratio
            lines.append(
                f"| `{bench}` | {what} | {fmt_time(rust)} | {label} | {fmt_time(t)} "
                f"| {ratio_s} | {rust_peak} | {py_peak} |"
            )
            rows += 1
        if rows == 0:
            lines.append(
                f"| `{bench}` | {what} | {fmt_time(rust)} | — | — | — | {rust_peak} | — |"
            )
    print("\n".join(lines))
    print()
    missed = [f"`{b}` vs {m} ({fmt_ratio(r)})" for (b, m), r in worst.items() if r < TARGET_RATIO]
    if missed:
        print(f"Below the {TARGET_RATIO:.0f}x target: " + "; ".join(missed) + ".")
    else:
        print(f"Every comparison is at least {TARGET_RATIO:.0f}x.")
    print(
        f"Python loop vs Rust: {'agree' if check.get('ok') else 'DISAGREE'} "
        f"(responses within rtol {check.get('rtol')}, grid maxima <= exact peaks: "
        f"{check.get('peaks_ok')}). python {py['python']}, control {py['control']}, "
        f"numpy {py['numpy']}, scipy {py['scipy']}, slycot {py['slycot']}; "
        f"ct.linfnorm: {py['linfnorm']}."
    )


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Helpers of `bench/run-tune` (standard library only).

    tune_bench.py time LOG LABEL -- CMD...   run CMD, append {"label", "seconds", "rc"}
                                             to the JSON-lines LOG (time.perf_counter,
                                             a monotonic clock); exits 0 whatever CMD did
    tune_bench.py ratio ANALYSIS.json         print the worst-case ratio of one
                                             `sea-synth analyze --json --rate` output
    tune_bench.py table OUT_DIR CASES...      print the Markdown table of run-tune

Worst-case hard-requirement ratio, from `sea-synth analyze --json --rate 1000`:
max over the specs with a bound other than `e` (the objective) of peak / bound, where
the passivity spec's peak is the scattering peak max |(Zbar - 1)/(Zbar + 1)| (> 1 exactly
where Re Zbar < 0), and b_def / min_env_damping of the sampled loop; when the
requirements (the rig profile) bound them, also the command noise du_rms / its bound and
the plant family's worst b_def / min_env_damping; infinity when the continuous or the
sampled loop, or the family's worst plant, is unstable. Feasible: every such spec `ok`
(passivity within `passivity_tol` = 1e-6), the loop stable, and the sampled check `ok`
(b_def <= min_env_damping + 1e-3 N s/m), and the command-noise and family checks `ok`
when required -- the rules `sea-synth tune` refuses by.
"""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
import time
from pathlib import Path


def cmd_time(argv):
    log, label = argv[0], argv[1]
    if argv[2] != "--":
        sys.exit("usage: tune_bench.py time LOG LABEL -- CMD...")
    cmd = argv[3:]
    t0 = time.perf_counter()
    rc = subprocess.call(cmd)
    dt = time.perf_counter() - t0
    with open(log, "a") as f:
        f.write(json.dumps({"label": label, "seconds": dt, "rc": rc}) + "\n")
    print(f"{label}: {dt:.2f} s (exit {rc})", file=sys.stderr)


def score(analysis: dict) -> dict:
    """gamma_e, the worst ratio and feasibility of one analyze JSON."""
    specs = {s["name"]: s for s in analysis["specs"]}
    ratios = {}
    ok = bool(analysis["stable"])
    for name, s in specs.items():
        if name == "e" or s["bound"] is None:
            continue
        ratios[name] = s["peak"] / s["bound"]
        ok = ok and bool(s["ok"])
    sm = analysis.get("sampled")
    stable = bool(analysis["stable"])
    if sm is not None:
        ratios["b_def"] = sm["b_def_n_s_per_m"] / sm["min_env_damping"]
        ok = ok and bool(sm["ok"])
        stable = stable and bool(sm["stable"])
    req = analysis["requirements"]
    cn = analysis.get("command_noise")
    if cn is not None and req.get("command_noise") is not None:
        n = cn["noise"]
        ratios["noise"] = n["du_rms_rad_s"] / cn["max_du_rms_rad_s"] if n else math.inf
        ok = ok and bool(cn["ok"])
    fam = analysis.get("family")
    if fam is not None and req.get("family") is not None:
        w = fam["worst_report"]
        ratios["family"] = w["b_def_n_s_per_m"] / w["min_env_damping"]
        ok = ok and bool(fam["ok"])
        stable = stable and bool(w["stable"])
    worst = max(ratios.values()) if stable else math.inf
    others = [v for k, v in ratios.items() if k != "passivity"]
    return {
        "gamma_e": specs["e"]["peak"],
        "worst_ratio": worst,
        "worst_other_ratio": (max(others) if others else None) if stable else math.inf,
        "ratios": ratios,
        "feasible": ok,
        "min_re_zbar_n_s_per_m": analysis["passivity"]["min_re_zbar"] / 0.00725**2,
        "b_def_n_s_per_m": sm["b_def_n_s_per_m"] if sm else None,
    }


def load_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def times(log: Path, label: str):
    if not log.is_file():
        return []
    rows = [json.loads(l) for l in log.read_text().splitlines() if l.strip()]
    return [r for r in rows if r["label"] == label]


def fmt_t(v):
    return "—" if v is None else f"{v:.2f} s"


def fmt_ratio(v):
    if v is None:
        return "—"
    if math.isinf(v):
        return "inf (unstable)"
    # Passivity sits at 1 + O(1e-8) for a loop that renders a lossless spring: keep the
    # digits that show how far above 1 it is.
    return f"{v:.8f}" if abs(v - 1.0) < 1e-4 else f"{v:.4f}"


def fmt_g(v):
    return "—" if v is None else f"{v:.5f}"


def worst_cell(s):
    """The worst ratio, and in brackets the worst of the non-passivity ratios (passivity
    sits at 1 + O(1e-8) in every design that renders a lossless spring at high
    frequency, so it hides how close the others are)."""
    if s is None:
        return "—"
    w, o = s["worst_ratio"], s["worst_other_ratio"]
    if math.isinf(w):
        return fmt_ratio(w)
    return f"{fmt_ratio(w)} ({'—' if o is None else f'{o:.3f}'})"


def cmd_table(argv):
    out = Path(argv[0])
    cases = argv[1:]
    log = out / "times.jsonl"
    peer = load_json(out / "peer.json") or {"cases": []}
    peer_cases = {f"{c['zd']:g}": c for c in peer["cases"]}
    dense = load_json(out / "dense-check.json") or {}
    rows = []
    summary = {"cases": {}}
    for z in cases:
        key = f"{float(z):g}"
        ours_t = times(log, f"tune {key}")
        ours_ok_runs = [r["seconds"] for r in ours_t]
        o_med = statistics.median(ours_ok_runs) if ours_ok_runs else None
        o_rc = sorted({r["rc"] for r in ours_t})
        pc = peer_cases.get(key)
        p_med = pc["time_median_s"] if pc else None
        oa = load_json(out / f"z{key}.analyze.json")
        pa = load_json(out / "peer" / f"zd-{key}.analyze.json")
        os_ = score(oa) if oa else None
        ps = score(pa) if pa else None
        ratio = (p_med / o_med) if (p_med and o_med) else None

        def feas(s):
            return "—" if s is None else ("yes" if s["feasible"] else "**no**")

        rows.append(
            f"| {key} | {fmt_t(o_med)} ({len(ours_ok_runs)}) | {fmt_t(p_med)}"
            f" ({len(pc['times_s']) if pc else 0}) | "
            f"{'—' if ratio is None else f'{ratio:.1f}x'} | "
            f"{fmt_g(os_ and os_['gamma_e'])} | {worst_cell(os_)} | "
            f"{fmt_g(ps and ps['gamma_e'])} | {worst_cell(ps)} | "
            f"{feas(os_)} / {feas(ps)} |"
        )
        summary["cases"][key] = {
            "ours_times_s": ours_ok_runs,
            "ours_exit_codes": o_rc,
            "ours_median_s": o_med,
            "peer_times_s": pc["times_s"] if pc else None,
            "peer_median_s": p_med,
            "peer_feasible_starts": pc["feasible_starts"] if pc else None,
            "ours": os_,
            "peer": ps,
            "peer_dense": pc.get("dense") if pc else None,
            "ours_dense": dense.get(str(out / f"z{key}.toml")),
        }
    print("| Zd/Ks | ours: median wall (runs) | peer: median wall (runs) | time ratio peer/ours "
          "| ours gamma_e | ours worst ratio (u, d, n, b_def, rig: noise, family) | peer gamma_e "
          "| peer worst ratio (u, d, n, b_def, rig: noise, family) "
          "| feasible ours / peer |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(r)
    print()
    # The independent dense-grid check of both tools' controllers (the peer's evaluator).
    print("Dense-grid check (20,000 points per band, `bench/tune_peer_slsqp.py --check`), "
          "and the peer's feasible starts:")
    print()
    print("| Zd/Ks | ours gamma_e | ours worst ratio | ours min Re Zbar (N s/m) | ours b_def (N s/m) "
          "| peer gamma_e | peer worst ratio | peer min Re Zbar (N s/m) | peer b_def (N s/m) "
          "| peer feasible starts |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for z in cases:
        key = f"{float(z):g}"
        c = summary["cases"][key]
        od, pd = c["ours_dense"], c["peer_dense"]

        def cols(d):
            if not d:
                return "— | — | — | —"
            return (f"{fmt_g(d['gamma_e'])} | {fmt_ratio(d['worst_ratio'])} | "
                    f"{d['min_re_zbar'] / 0.00725**2:.2e} | {d.get('b_def_n_s_per_m', float('nan')):.3f}")

        fs = c["peer_feasible_starts"]
        n = peer.get("starts", "?")
        print(f"| {key} | {cols(od)} | {cols(pd)} | {'—' if fs is None else f'{fs}/{n}'} |")
    sweep = times(log, "sweep")
    if sweep:
        s = [r["seconds"] for r in sweep]
        summary["sweep_times_s"] = s
        summary["sweep_exit_codes"] = sorted({r["rc"] for r in sweep})
        print()
        print(f"Sweep `sea-synth sweep --zd 0:1:0.05` (21 stiffnesses): median "
              f"{statistics.median(s):.1f} s over {len(s)} run(s) "
              f"({', '.join(f'{v:.1f}' for v in s)} s; exit {summary['sweep_exit_codes']}).")
    (out / "summary.json").write_text(
        json.dumps(summary, indent=2, default=str).replace("Infinity", "null") + "\n")


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    cmd, argv = sys.argv[1], sys.argv[2:]
    if cmd == "time":
        cmd_time(argv)
    elif cmd == "ratio":
        print(json.dumps(score(json.loads(Path(argv[0]).read_text()))))
    elif cmd == "table":
        cmd_table(argv)
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()

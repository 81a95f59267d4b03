#!/usr/bin/env python3
"""The closed-loop frequency response and band peaks of `synth/benches/freqresp.rs`,
timed with python-control (PyPI `control`) on the same loop and the same grid.

The loop is built the way a python-control user would: `ct.tf` for G1, K1 and K2,
`ct.ss`, and `ct.interconnect` with named signals, using the conventions of
`synth/src/closed_loop.rs`:

    tau_h = -Ks phi_h + G1 (u + d)       y   = tau_h + n
    tau_d = -Zd phi_h                    e   = tau_d - tau_h
    e_m   = tau_d - y                    u   = K1 y + K2 e_m

with exogenous inputs [phi_h, d, n] and outputs [tau_h, e, u]. The requirements'
transfers follow `synth/src/analysis.rs::spec_transfer`: the scattering
S = (Zbar - 1)/(Zbar + 1) with Zbar = Z/s and Z = -T_{phi_h tau_h}, the weighted error
W_e T_{phi_h e}, and the plain channels for u, d, du, n, nu.

Timed (median of `--repeat` runs, each run repeating the call until it lasts >= 50 ms):
  - `ct.frequency_response(sys, w)` on the 10,000-point grid, SISO phi_h -> tau_h and
    the 3x3 loop;
  - each band peak as a python-control user without slycot computes it: the maximum of
    |T(jw)| over the same 10,000-point grid clipped to the band;
  - with slycot installed, `ct.frequency_response` uses slycot's `tb05ad` (Laub's
    Hessenberg method, as the Rust code); both paths are timed, the one without slycot
    by making python-control's slycot call fail, which is the code path it takes when
    slycot is missing. `ct.linfnorm` (slycot's `ab13dd`, a Hamiltonian method like the
    Rust `band_peak`) needs slycot and only covers the whole axis: it is timed for the
    full-band requirements (passivity, d, du).

With `--reference FILE` (written by the Rust bench when `SEA_FREQRESP_REFERENCE=FILE`)
the plant, controller, bands and weight are taken from that file and the Python loop
is checked against the Rust responses at the file's frequencies; a mismatch exits 1.

Prints one JSON object (timings in seconds). Needs `pip install control numpy scipy`
(and optionally `pip install slycot`); `bench/run-freqresp` installs them.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

try:
    import control as ct
except ImportError:  # pragma: no cover - message for a fresh machine
    sys.exit("python-control is missing: pip install control numpy scipy")

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONTROLLER = ROOT / "controllers" / "paper-hinf-0.6.toml"

# The paper's rig (synth/src/plant.rs, SeaPlant::default(); paper eq. 15), used when no
# reference file is given.
PAPER_KS = 0.0484
PAPER_G1 = ([-0.1064, -279.4], [1.0, 81.64, 5821.0, 1389.0])
# synth/src/requirements.rs: Requirements::paper, ErrorWeight::default.
PAPER_WEIGHT_E = {"m": 2.0, "a": 0.1, "wb_hz": 6.0}
PAPER_BANDS_HZ = {
    "passivity": (0.0, math.inf),
    "e": (0.0, 6.0),
    "u": (0.0, 6.0),
    "d": (0.0, math.inf),
    "du": (0.0, math.inf),
    "n": (20.0, math.inf),
    "nu": (20.0, math.inf),
}
SPEC_ORDER = ["passivity", "e", "u", "d", "du", "n", "nu"]
# Relative agreement required between the Python and Rust responses.
CHECK_RTOL = 1e-8
# A grid maximum may not exceed the exact peak by more than this (relative), and
# ct.linfnorm must agree with it to this.
PEAK_RTOL_ABOVE = 1e-9
PEAK_RTOL_LINFNORM = 1e-6


def inf_if_none(v):
    return math.inf if v is None else float(v)


def read_controller(path: Path):
    with open(path, "rb") as f:
        doc = tomllib.load(f)

    def channel(key):
        t = doc.get(key)
        if t is None:
            return ([0.0], [1.0])
        if "num" not in t or "den" not in t:
            sys.exit(f"{path}: [{key}] is not a rational channel (num/den); not supported")
        return (t["num"], t["den"])

    return doc["zd_ratio"], channel("k1"), channel("k2")


def build_loop(ks, g1, zd_ratio, k1, k2):
    """The closed loop [phi_h, d, n] -> [tau_h, e, u] with ct.interconnect."""
    zd = zd_ratio * ks
    G1 = ct.ss(ct.tf(*g1), inputs="v", outputs="g", name="G1")
    K1 = ct.ss(ct.tf(*k1), inputs="y", outputs="u1", name="K1")
    K2 = ct.ss(ct.tf(*k2), inputs="e_m", outputs="u2", name="K2")
    spring = ct.ss([], [], [], [[-ks]], inputs="phi_h", outputs="tau_s", name="spring")
    desired = ct.ss([], [], [], [[-zd]], inputs="phi_h", outputs="tau_d", name="Zd")
    blocks = [
        G1,
        K1,
        K2,
        spring,
        desired,
        ct.summing_junction(["u", "d"], "v", name="sum_v"),
        ct.summing_junction(["g", "tau_s"], "tau_h", name="sum_tau"),
        ct.summing_junction(["tau_h", "n"], "y", name="sum_y"),
        ct.summing_junction(["tau_d", "-tau_h"], "e", name="sum_e"),
        ct.summing_junction(["tau_d", "-y"], "e_m", name="sum_em"),
        ct.summing_junction(["u1", "u2"], "u", name="sum_u"),
    ]
    return ct.interconnect(
        blocks, inputs=["phi_h", "d", "n"], outputs=["tau_h", "e", "u"], name="loop"
    )


def spec_systems(cl, weight_e):
    """The transfer each requirement bounds (analysis.rs::spec_transfer)."""
    wb = 2 * math.pi * weight_e["wb_hz"]
    We = ct.ss(ct.tf([1.0 / weight_e["m"], wb], [1.0, wb * weight_e["a"]]))
    Z = -cl[0, 0]
    Zbar = Z * ct.ss(ct.tf([1.0], [1.0, 0.0]))
    S = 1 - 2 * ct.feedback(1, Zbar)  # (Zbar - 1)/(Zbar + 1) = 1 - 2/(1 + Zbar)
    return {
        "passivity": S,
        "e": We * cl[1, 0],
        "u": cl[2, 0],
        "d": cl[0, 1],
        "du": cl[2, 1],
        "n": cl[0, 2],
        "nu": cl[2, 2],
    }


def grid_peak(sys_, w_band):
    """max |T(jw)| over the band's grid points: what a user without slycot does."""
    mag = np.abs(ct.frequency_response(sys_, w_band).complex).reshape(-1)
    i = int(np.argmax(mag))
    return float(mag[i]), float(w_band[i])


def median_time(fn, repeat, min_run_s=0.05):
    """Median seconds per call over `repeat` runs of `number` calls each."""
    fn()  # warm up
    number = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        dt = time.perf_counter() - t0
        if dt >= min_run_s or number >= 10_000:
            break
        number *= 2 if dt * 4 >= min_run_s else 10
    runs = [dt / number]
    for _ in range(repeat - 1):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) / number)
    return float(np.median(runs))


class NoSlycot:
    """python-control's frequency-response path without slycot: its `slycot_laub`
    raises, and `StateSpace.horner` falls back to one `numpy.linalg.solve` per
    frequency, exactly as when slycot is not installed."""

    def __enter__(self):
        if not hasattr(ct.StateSpace, "slycot_laub"):
            sys.exit("python-control >= 0.10 is needed (StateSpace.slycot_laub)")
        self.saved = ct.StateSpace.slycot_laub

        def missing(self_, x):
            raise ImportError("slycot disabled for this measurement")

        ct.StateSpace.slycot_laub = missing
        return self

    def __exit__(self, *exc):
        ct.StateSpace.slycot_laub = self.saved
        return False


def slycot_version():
    try:
        import slycot  # noqa: F401

        return getattr(slycot, "__version__", "unknown")
    except ImportError:
        return None


def check_against_reference(cl, specs, ref):
    """Relative error of the Python responses against the Rust ones."""
    w = np.asarray(ref["check_w_rad_s"], dtype=float)
    want = np.array(
        [[[complex(*v) for v in row] for row in g] for g in ref["mimo"]]
    )  # [freq, out, in]
    got = np.moveaxis(ct.frequency_response(cl, w, squeeze=False).complex, -1, 0)
    rel = np.abs(got - want) / np.maximum(np.abs(want), 1e-300)
    result = {"mimo_max_rel_err": float(rel.max()), "specs": {}}
    ok = rel.max() <= CHECK_RTOL
    for name, sys_ in specs.items():
        want_s = np.array([complex(*v) for v in ref["specs"][name]["values"]])
        got_s = ct.frequency_response(sys_, w, squeeze=False).complex.reshape(-1)
        err = float((np.abs(got_s - want_s) / np.abs(want_s)).max())
        result["specs"][name] = err
        ok = ok and err <= CHECK_RTOL
    result["rtol"] = CHECK_RTOL
    result["ok"] = bool(ok)
    return result


def check_peaks(peaks, ref, check):
    """Grid maxima are lower bounds of the exact (Rust) peaks; linfnorm agrees."""
    bad = []
    for name, by_method in peaks.items():
        exact = inf_if_none(ref["specs"][name]["peak"])
        for method, p in by_method.items():
            if method == "linfnorm":
                if abs(p["gain"] - exact) > PEAK_RTOL_LINFNORM * exact:
                    bad.append(f"{name}: linfnorm {p['gain']!r} vs Rust {exact!r}")
            elif p["gain"] > exact * (1 + PEAK_RTOL_ABOVE):
                bad.append(f"{name}: {method} max {p['gain']!r} above Rust peak {exact!r}")
    check["peaks_ok"] = not bad
    check["peak_problems"] = bad
    check["ok"] = bool(check["ok"] and not bad)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference", type=Path, help="JSON written by the Rust bench")
    ap.add_argument("--controller", type=Path, default=DEFAULT_CONTROLLER)
    ap.add_argument("--repeat", type=int, default=7, help="runs per median (default 7)")
    ap.add_argument("--out", type=Path, help="also write the JSON here")
    args = ap.parse_args()

    ref = json.loads(args.reference.read_text()) if args.reference else None
    controller = (Path(ref["controller"]) if ref else args.controller).resolve()
    zd_ratio, k1, k2 = read_controller(controller)
    if ref:
        ks = ref["ks_nm_per_rad"]
        g1 = (ref["g1"]["num"], ref["g1"]["den"])
        weight_e = ref["weight_e"]
        bands = {k: tuple(map(inf_if_none, v["band_rad_s"])) for k, v in ref["specs"].items()}
        grid = ref["grid"]
    else:
        ks, g1, weight_e = PAPER_KS, PAPER_G1, PAPER_WEIGHT_E
        bands = {k: (2 * math.pi * lo, 2 * math.pi * hi) for k, (lo, hi) in PAPER_BANDS_HZ.items()}
        grid = {"lo_hz": 0.01, "hi_hz": 1000.0, "points": 10_000}

    # analysis::log_grid_rad_s: 2 pi exp(linspace(ln lo, ln hi, points)).
    w = 2 * math.pi * np.exp(
        np.linspace(math.log(grid["lo_hz"]), math.log(grid["hi_hz"]), grid["points"])
    )

    cl = build_loop(ks, g1, zd_ratio, k1, k2)
    siso = cl[0, 0]
    specs = spec_systems(cl, weight_e)
    out = {
        "python": platform.python_version(),
        "control": ct.__version__,
        "numpy": np.__version__,
        "scipy": __import__("scipy").__version__,
        "slycot": slycot_version(),
        "controller": str(controller),
        "order": cl.nstates,
        "grid": grid,
        "repeat": args.repeat,
    }
    if ref:
        out["check"] = check_against_reference(cl, specs, ref)

    modes = ["numpy"] + (["slycot"] if out["slycot"] else [])
    timings = {}
    peaks = {}
    for mode in modes:
        ctx = NoSlycot() if mode == "numpy" else None
        if ctx:
            ctx.__enter__()
        try:
            t = {
                "freqresp_10k_siso": median_time(
                    lambda: ct.frequency_response(siso, w), args.repeat
                ),
                "freqresp_10k_mimo": median_time(
                    lambda: ct.frequency_response(cl, w), args.repeat
                ),
            }
            for name in SPEC_ORDER:
                lo, hi = bands[name]
                sys_ = specs[name]

                def peak(sys_=sys_, lo=lo, hi=hi):
                    return grid_peak(sys_, w[(w >= lo) & (w <= hi)])

                t[f"peak_{name}"] = median_time(peak, args.repeat)
                g, wp = peak()
                peaks.setdefault(name, {})[f"grid_{mode}"] = {"gain": g, "w_rad_s": wp}
        finally:
            if ctx:
                ctx.__exit__(None, None, None)
        timings[mode] = t

    if out["slycot"]:
        t = {}
        for name in SPEC_ORDER:
            lo, hi = bands[name]
            if lo == 0.0 and math.isinf(hi):
                sys_ = specs[name]
                t[f"peak_{name}"] = median_time(lambda sys_=sys_: ct.linfnorm(sys_), args.repeat)
                g, wp = ct.linfnorm(sys_)
                peaks[name]["linfnorm"] = {"gain": float(g), "w_rad_s": float(wp)}
        timings["linfnorm"] = t
        out["linfnorm"] = "available (slycot ab13dd); whole axis only"
    else:
        out["linfnorm"] = "unavailable: ct.linfnorm needs slycot (pip install slycot)"

    out["timings_s"] = timings
    out["peaks"] = peaks
    if ref:
        check_peaks(peaks, ref, out["check"])
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    if ref and not out["check"]["ok"]:
        print(
            f"python_control_freqresp: the Python loop disagrees with the Rust one "
            f"(rtol {CHECK_RTOL}): {out['check']}",
            file=sys.stderr,
        )
        sys.exit(1)


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Peer baseline for `sea-synth tune`: the same gridded synthesis problem solved the way
a user without MATLAB would, with python-control for the plant's responses and
`scipy.optimize.minimize(method="SLSQP")` over frequency-gridded constraints.

Problem (the conventions of `synth/src/closed_loop.rs`, README "Conventions"):

    tau_h = -Ks phi_h + G1 (u + d)      y = tau_h + n
    tau_d = -Zd phi_h                   e = tau_d - tau_h
    u = K1 y + K2 (tau_d - y)           G1(s) = -(0.1064 s + 279.4)/(s^3 + 81.64 s^2 + 5821 s + 1389)
    Ks = 0.0484 Nm/rad, r = 7.25 mm     W_e(s) = (s/2 + wb)/(s + 0.1 wb), wb = 2 pi 6 rad/s

K1 and K2 are each a proper order-3 transfer function with its own poles (`order:3`).

Parameterization (the same scaling as `synth/src/tune/structure.rs`): in the
normalized variable x = s / 1000,

    Kc(s) = 1000 (b0 + b1 x + b2 x^2 + b3 x^3) / (a0 + a1 x + a2 x^2 + x^3),  c = 1, 2,

7 parameters per channel, 14 in all, plus the epigraph variable t.

Epigraph problem, solved by SLSQP (gradients of the constraints by scipy's default
2-point finite differences; the objective's gradient, d t / d (theta, t) = e_t, is given):

    min t  s.t.  |W_e T_{phi e}(jw_i)| / gamma_1(Zd) <= t          w_i: 120 log pts, 1e-4..6 Hz
                 |T_{phi u}(jw_i)| <= 44 (1 - 1e-3)                w_i: 100 log pts, 1e-4..6 Hz
                 |T_{d tau}(jw_i)| <= 0.03 (1 - 1e-3)              w_i: 250 log pts, 1e-4..1e5 Hz
                 |T_{n tau}(jw_i)| <= 0.3 (1 - 1e-3)               w_i: 150 log pts, 20..1e5 Hz
                 Re Zbar(jw_i) / r^2 >= -1e-4 N s/m                w_i: 400 log pts, 1e-4..1e5 Hz
                 closed-loop decay rate max Re p <= -0.1 rad/s     (roots of the char. polynomial)
    and unless --continuous, the loop as it runs at --rate (ZOH G1, Tustin K, one-sample delay):
                 -Re Zbar_d(w_i) / r^2 <= 1.0 (1 - 1e-3) N s/m     w_i: 300 log pts, 1e-3 Hz..Nyquist
                 sampled decay rate  ln max|z| * rate <= -0.1 rad/s

with the bound t >= 0. gamma_1(Zd) is the paper's bound (0.054, 0.029, 0.016, 0.004 at
0, 0.3, 0.6, 0.9 Ks), used only to scale t. The bound margins 1e-3 and the passivity
slack 1e-4 N s/m are the ones `sea-synth tune` uses. The passivity rows are scaled by
asinh(v / 1e-3 N s/m) (continuous) and asinh(v / 1 N s/m) (sampled), as ours are, so
that the 1e4 N s/m deficits of a random start do not swamp the QP; the stability rows
are divided by 10 rad/s. An iterate whose continuous or sampled loop is unstable has
every row lowered by 100, so that SLSQP's line search rejects the step ("reject or
penalize"). The bound on t and this penalty are the two changes from the plainest
formulation; without them (tried while writing this script) most starts end unstable:
SLSQP drives t far below zero through the unstable region, where the frequency rows
mean nothing.

How the responses are evaluated: python-control builds G1 and W_e (`ct.tf`) and the
ZOH discretization of G1 (`ct.c2d(G1, 1/rate, "zoh")`), and `ct.frequency_response`
evaluates them once on every grid (they do not depend on the parameters). At each
iterate K1, K2 are evaluated directly with numpy (vectorized polynomial evaluation of
the tf's) and the loop is closed algebraically per frequency:
M = 1/(1 - (K1 - K2) G), T = P_oi + P_ou M (K P_yi). The Tustin controller at
z = e^{jwT} equals K at the warped point s = j (2/T) tan(wT/2), so "Tustin of K at each
iterate" costs one more polynomial evaluation (checked against
`ct.c2d(K, T, "tustin")` for every result). Building the loop with `ct.interconnect`
and calling `ct.frequency_response` at each iterate gives the same numbers (checked
for every result, `cross_check`) but costs 30-60x more per evaluation (17-40 ms against
0.3-0.7 ms on the 2-core VM; measured for every result and reported as `per_eval_s`),
which would make SLSQP's finite differences (15 evaluations per Jacobian) impractical. Stability:
roots of the closed-loop characteristic polynomial D_G D_1 D_2 - N_G (N_1 D_2 - N_2 D_1)
(continuous) and of its sampled counterpart (degree 10), with `numpy.roots`.

Starts: `--starts` (default 8, as `sea-synth tune`) seeded random starts drawn like
ours: real poles log-uniform over a decade either side of 1000 rad/s, numerators with
the sign of G1(0) times uniform draws, the whole shrunk by 0.3 until both loops are
stable. The starts run on a multiprocessing pool of `--workers` processes (default: the
number of cores, as ours uses). The best start is the feasible one (by the dense check
below) with the least weighted error peak, else the one with the least worst ratio.

Independent check (dense grids, not the optimization grids): each band is re-evaluated
on `--dense` (default 20,000) log-spaced points (bands that start at 0 start at 1e-5 Hz,
infinite ones end at 1e6 Hz; the sampled loop from 1e-3 Hz to 0.9999 Nyquist), and:

    gamma_e       = max |W_e T_{phi e}| on [0, 6 Hz]        (the objective, unweighted by gamma_1)
    ratio_u, _d, _n = max |T| / bound on the band
    ratio_passivity = max |(Zbar - 1)/(Zbar + 1)| over all w (the scattering peak, as
                    `sea-synth analyze`; > 1 exactly where Re Zbar < 0), also min Re Zbar
    ratio_b_def   = b_def / 1.0 N s/m, b_def = max(0, -min Re Zbar_d) / r^2 (sampled loop)
    worst_ratio   = max of the ratios above (ratio_b_def only when the sampled loop is
                    constrained), infinity when either loop is unstable
    feasible      = stable, ratio_passivity <= 1 + 1e-6, the gain ratios <= 1,
                    b_def <= 1.0 + 1e-3 N s/m (the tolerances of `sea-synth analyze`)

Each result is also written as a controller file (`--out-dir`, `zd-Z.toml`) that
`sea-synth analyze` reads, so the same exact analysis can score both tools.

Prints one JSON object. Needs `pip install control numpy scipy` (bench/run-tune does it).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy
from scipy.optimize import minimize

try:
    import control as ct
except ImportError:  # pragma: no cover - message for a fresh machine
    sys.exit("python-control is missing: pip install control numpy scipy")

HERE = Path(__file__).resolve().parent

KS = 0.0484
G1_NUM = [-0.1064, -279.4]
G1_DEN = [1.0, 81.64, 5821.0, 1389.0]
R_WINCH = 0.00725
R2 = R_WINCH * R_WINCH
WB = 2 * math.pi * 6.0
WE_NUM = [0.5, WB]
WE_DEN = [1.0, 0.1 * WB]
W_E_HZ, W_U_HZ, W_N_HZ = 6.0, 6.0, 20.0
GAMMA_2, GAMMA_3, GAMMA_5 = 44.0, 0.03, 0.3
MIN_ENV_DAMPING = 1.0
PAPER_GAMMA_1 = [(0.0, 0.054), (0.3, 0.029), (0.6, 0.016), (0.9, 0.004)]
# As sea-synth tune (synth/src/tune/problem.rs).
BOUND_MARGIN = 1e-3
PASSIVITY_SLACK = 1e-4  # N s/m
STABILITY_MARGIN = 0.1  # rad/s
# Subtracted from every constraint row of an unstable iterate.
UNSTABLE_PENALTY = 100.0
# As sea-synth analyze.
PASSIVITY_TOL = 1e-6
DAMPING_TOL = 1e-3
# Scaling of the parameterization (synth/src/tune/structure.rs).
W_S = 1000.0
G_S = 1000.0
ORDER = 3
NPAR = 2 * (2 * ORDER + 1)


def psub(a, b):
    """a - b for descending polynomial coefficient arrays."""
    if len(a) < len(b):
        a, b, sign = b, a, -1.0
    else:
        sign = 1.0
    out = a.copy()
    out[len(a) - len(b) :] -= b
    return sign * out


def paper_gamma_1(zd):
    t = PAPER_GAMMA_1
    if zd <= t[0][0]:
        return t[0][1]
    for (z0, g0), (z1, g1) in zip(t, t[1:]):
        if zd <= z1:
            return g0 + (g1 - g0) * (zd - z0) / (z1 - z0)
    return t[-1][1]


def log_grid_hz(lo, hi, n):
    return np.exp(np.linspace(math.log(lo), math.log(hi), n))


def split(theta):
    """(num, den) of each channel, lowest power of x first, den without its leading 1."""
    n = ORDER
    m = 2 * n + 1
    return [(theta[c * m : c * m + n + 1], theta[c * m + n + 1 : (c + 1) * m]) for c in range(2)]


def eval_k(theta, xpow):
    """K1, K2 at the points whose powers of x are the columns of xpow (npts x 4)."""
    out = []
    for num, den in split(theta):
        nv = xpow @ num * G_S
        dv = xpow[:, :ORDER] @ den + xpow[:, ORDER]
        out.append(nv / dv)
    return out


def to_tf(theta):
    """The controller as descending-in-s (num, den) pairs, as sea-synth writes them."""
    n = ORDER
    chans = []
    for num, den in split(theta):
        nn = [num[i] * G_S * W_S ** (n - i) for i in range(n, -1, -1)]
        dd = [1.0] + [den[i] * W_S ** (n - i) for i in range(n - 1, -1, -1)]
        chans.append((nn, dd))
    return chans


def theta_from_tf(chans):
    """Inverse of `to_tf`: descending (num, den) pairs of order <= 3 to parameters."""
    n = ORDER
    theta = np.zeros(NPAR)
    for c, (nn, dd) in enumerate(chans):
        off = c * (2 * n + 1)
        if nn is None:  # a zero channel: K = 0 over (x + 1)^3
            nn, dd = [0.0], list(np.poly([-W_S] * n))
        nn = np.asarray(nn, float)
        dd = np.asarray(dd, float)
        if len(dd) != n + 1 or len(nn) > n + 1:
            raise ValueError(f"channel {c + 1} is not a proper order-{n} transfer function")
        nn = np.concatenate([np.zeros(n + 1 - len(nn)), nn]) / dd[0]
        dd = dd / dd[0]
        for i in range(n + 1):  # coefficient of s^i is nn[n - i]
            theta[off + i] = nn[n - i] / (G_S * W_S ** (n - i))
        for i in range(n):
            theta[off + n + 1 + i] = dd[n - i] / W_S ** (n - i)
    return theta


def read_controller(path):
    import tomllib

    with open(path, "rb") as f:
        doc = tomllib.load(f)
    chans = []
    for key in ("k1", "k2"):
        t = doc.get(key)
        if t is None:
            chans.append((None, None))
        elif "num" in t and "den" in t:
            chans.append((t["num"], t["den"]))
        else:
            raise ValueError(f"{path}: [{key}] is not a rational channel (num/den)")
    return float(doc["zd_ratio"]), theta_from_tf(chans)


class Problem:
    """The gridded problem for one stiffness: plant responses precomputed with
    python-control, controller evaluated with numpy."""

    def __init__(self, zd, rate, continuous, grids):
        self.zd = zd
        self.zdk = zd * KS
        self.scale = paper_gamma_1(zd)
        self.rate = rate
        self.dt = 1.0 / rate
        self.continuous = continuous
        self.G1 = ct.tf(G1_NUM, G1_DEN)
        self.We = ct.tf(WE_NUM, WE_DEN)
        self.G1d = ct.c2d(self.G1, self.dt, "zoh")
        nd, dd = ct.tfdata(self.G1d)
        self.g1d_num = np.trim_zeros(np.asarray(nd[0][0], float), "f")
        self.g1d_den = np.asarray(dd[0][0], float)
        # G1 in x = s / W_S, descending, scaled so that the leading den coefficient is 1.
        deg = len(G1_DEN) - 1
        den_x = np.array([c * W_S ** (deg - i) for i, c in enumerate(G1_DEN)])
        num_deg = len(G1_NUM) - 1
        num_x = np.array([c * W_S ** (num_deg - i) for i, c in enumerate(G1_NUM)])
        lead = den_x[0]
        self.g1_den_x = den_x / lead
        self.g1_num_x = num_x / lead
        # Row i: the Tustin image of x^(ORDER - i), (k (z - 1))^(ORDER - i) (z + 1)^i.
        k = 2.0 / (self.dt * W_S)
        rows = []
        for i in range(ORDER + 1):
            r = np.array([1.0])
            for _ in range(ORDER - i):
                r = np.convolve(r, [k, -k])
            for _ in range(i):
                r = np.convolve(r, [1.0, 1.0])
            rows.append(r)
        self.tustin = np.array(rows)
        self.g1d_den_z = np.convolve(self.g1d_den, [1.0, 0.0])  # z D_Gd: the delay
        self.groups = {}
        for name, (lo, hi, npts) in grids.items():
            if name == "b_def" and continuous:
                continue
            self.groups[name] = self.points(log_grid_hz(lo, hi, npts), sampled=(name == "b_def"))

    def points(self, f_hz, sampled):
        w = 2 * math.pi * np.asarray(f_hz, float)
        if sampled:
            z = np.exp(1j * w * self.dt)
            g = np.array(ct.frequency_response(self.G1d, w).complex).reshape(-1) / z  # one-sample delay
            s = 1j * (2.0 / self.dt) * np.tan(w * self.dt / 2.0)  # Tustin's warped point
            we = np.ones_like(g)
        else:
            g = np.array(ct.frequency_response(self.G1, w).complex).reshape(-1)
            we = np.array(ct.frequency_response(self.We, w).complex).reshape(-1)
            s = 1j * w
        x = s / W_S
        xpow = np.stack([np.ones_like(x), x, x * x, x * x * x], axis=1)
        return {"w": w, "g": g, "we": we, "xpow": xpow}

    def transfers(self, theta, pts, which):
        k1, k2 = eval_k(theta, pts["xpow"])
        g = pts["g"]
        kdiff = k1 - k2
        m = 1.0 / (1.0 - kdiff * g)
        out = {}
        if which & {"e", "u", "tau", "zbar"}:
            kyi = -KS * k1 + (KS - self.zdk) * k2  # K P_y,phi
            if "e" in which:
                out["e"] = pts["we"] * ((KS - self.zdk) - g * m * kyi)
            if "u" in which:
                out["u"] = m * kyi
            if "zbar" in which:
                tau = -KS + g * m * kyi
                out["zbar"] = -tau / (1j * pts["w"])
        if "d" in which:
            out["d"] = g * m
        if "n" in which:
            out["n"] = g * m * kdiff
        return out

    # Stability ---------------------------------------------------------------
    def char_polys(self, theta):
        (n1, d1), (n2, d2) = split(theta)
        # Descending polynomials in x.
        N1 = np.asarray(n1)[::-1] * G_S
        N2 = np.asarray(n2)[::-1] * G_S
        D1 = np.concatenate([[1.0], np.asarray(d1)[::-1]])
        D2 = np.concatenate([[1.0], np.asarray(d2)[::-1]])
        conv = np.convolve
        cont = psub(conv(self.g1_den_x, conv(D1, D2)),
                    conv(self.g1_num_x, psub(conv(N1, D2), conv(N2, D1))))
        disc = None
        if not self.continuous:
            # Tustin, x = k (z - 1)/(z + 1), through by (z + 1)^3: a fixed linear map.
            N1z, D1z, N2z, D2z = (p @ self.tustin for p in (N1, D1, N2, D2))
            disc = psub(conv(self.g1d_den_z, conv(D1z, D2z)),
                        conv(self.g1d_num, psub(conv(N1z, D2z), conv(N2z, D1z))))
        return cont, disc

    def decay_rates(self, theta):
        """(continuous max Re p, sampled ln max|z| * rate or None), rad/s."""
        if not np.all(np.isfinite(theta)):
            return math.inf, math.inf
        cont, disc = self.char_polys(theta)
        try:
            a = float(np.max(np.roots(cont).real)) * W_S
            b = None
            if disc is not None:
                b = float(math.log(max(np.max(np.abs(np.roots(disc))), 1e-300)) * self.rate)
        except (np.linalg.LinAlgError, ValueError):
            return math.inf, math.inf
        return a, b

    def is_stable(self, theta):
        a, b = self.decay_rates(theta)
        return a < 0 and (b is None or b < 0)

    # The SLSQP functions -----------------------------------------------------
    def constraints(self, x):
        """The vector c(x) >= 0 of the epigraph problem."""
        theta, t = x[:-1], x[-1]
        gr = self.groups
        rows = []
        e = self.transfers(theta, gr["e"], {"e"})["e"]
        rows.append(t - np.abs(e) / self.scale)
        u = self.transfers(theta, gr["u"], {"u"})["u"]
        rows.append(1.0 - np.abs(u) / (GAMMA_2 * (1 - BOUND_MARGIN)))
        d = self.transfers(theta, gr["d"], {"d"})["d"]
        rows.append(1.0 - np.abs(d) / (GAMMA_3 * (1 - BOUND_MARGIN)))
        n = self.transfers(theta, gr["n"], {"n"})["n"]
        rows.append(1.0 - np.abs(n) / (GAMMA_5 * (1 - BOUND_MARGIN)))
        zb = self.transfers(theta, gr["passivity"], {"zbar"})["zbar"]
        rows.append(np.arcsinh((zb.real / R2 + PASSIVITY_SLACK) / 1e-3))
        a, b = self.decay_rates(theta)
        rows.append(np.array([(-a - STABILITY_MARGIN) / 10.0]))
        if not self.continuous:
            zbd = self.transfers(theta, gr["b_def"], {"zbar"})["zbar"]
            limit = MIN_ENV_DAMPING * (1 - BOUND_MARGIN)
            rows.append(np.arcsinh((zbd.real / R2 + limit) / limit))
            rows.append(np.array([(-b - STABILITY_MARGIN) / 10.0]))
        c = np.concatenate(rows)
        c = np.where(np.isfinite(c), c, -1e6)
        if not (a < 0 and (b is None or b < 0)):
            # Unstable: the frequency rows mean nothing; make the step look much worse
            # so that SLSQP's line search (an L1 merit) rejects it.
            c = c - UNSTABLE_PENALTY
        return c

    def objective_peak(self, theta):
        e = self.transfers(theta, self.groups["e"], {"e"})["e"]
        return float(np.max(np.abs(e)) / self.scale)


def dense_check(zd, theta, rate, continuous, npts):
    """The independent evaluation on dense grids (see the module docs)."""
    pr = Problem(zd, rate, continuous, {})
    nyq = rate / 2.0 * 0.9999
    out = {}
    a, b = pr.decay_rates(theta)
    out["max_re_pole_rad_s"] = a
    out["stable"] = bool(a < 0)
    if b is not None:
        out["sampled_decay_rad_s"] = b
    sampled_stable = b is not None and b < 0

    def peak(f_lo, f_hi, key, scale=1.0):
        pts = pr.points(log_grid_hz(f_lo, f_hi, npts), sampled=False)
        v = np.abs(pr.transfers(theta, pts, {key})[key]) / scale
        i = int(np.argmax(v))
        return float(v[i]), float(pts["w"][i] / (2 * math.pi))

    out["gamma_e"], out["gamma_e_hz"] = peak(1e-5, W_E_HZ, "e")
    out["ratio_u"], _ = peak(1e-5, W_U_HZ, "u", GAMMA_2)
    out["ratio_d"], _ = peak(1e-5, 1e6, "d", GAMMA_3)
    out["ratio_n"], _ = peak(W_N_HZ, 1e6, "n", GAMMA_5)
    pts = pr.points(log_grid_hz(1e-5, 1e6, npts), sampled=False)
    zb = pr.transfers(theta, pts, {"zbar"})["zbar"]
    out["ratio_passivity"] = float(np.max(np.abs((zb - 1) / (zb + 1))))
    out["min_re_zbar"] = float(np.min(zb.real))
    ratios = [out["ratio_passivity"], out["ratio_u"], out["ratio_d"], out["ratio_n"]]
    feasible = (
        out["stable"]
        and out["ratio_passivity"] <= 1 + PASSIVITY_TOL
        and max(out["ratio_u"], out["ratio_d"], out["ratio_n"]) <= 1.0
    )
    if b is not None:
        ptsd = pr.points(log_grid_hz(1e-3, nyq, npts), sampled=True)
        zbd = pr.transfers(theta, ptsd, {"zbar"})["zbar"]
        bdef = max(0.0, -float(np.min(zbd.real))) / R2
        out["b_def_n_s_per_m"] = bdef
        out["ratio_b_def"] = bdef / MIN_ENV_DAMPING
        out["sampled_stable"] = bool(sampled_stable)
        if not continuous:
            ratios.append(out["ratio_b_def"])
            feasible = feasible and sampled_stable and bdef <= MIN_ENV_DAMPING + DAMPING_TOL
    stable_all = out["stable"] and (continuous or sampled_stable)
    out["worst_ratio"] = float(max(ratios)) if stable_all else math.inf
    out["feasible"] = bool(feasible)
    return out


def cross_check(zd, theta, rate):
    """The numpy loop against python-control's own: ct.interconnect of the same blocks
    (bench/python_control_freqresp.py::build_loop) and ct.c2d(K, T, 'tustin')."""
    sys.path.insert(0, str(HERE))
    from python_control_freqresp import build_loop  # noqa: E402

    (n1, d1), (n2, d2) = to_tf(theta)
    cl = build_loop(KS, (G1_NUM, G1_DEN), zd, (n1, d1), (n2, d2))
    f = np.array([0.01, 0.3, 3.0, 6.0, 12.0, 20.0, 100.0, 400.0])
    w = 2 * math.pi * f
    pr = Problem(zd, rate, False, {})
    pts = pr.points(f, sampled=False)
    mine = pr.transfers(theta, pts, {"zbar", "u", "d", "n"})
    ref = ct.frequency_response(cl, w, squeeze=False).complex  # [out, in, freq]
    pairs = [(-ref[0, 0] / (1j * w), mine["zbar"]), (ref[2, 0], mine["u"]),
             (ref[0, 1], mine["d"]), (ref[0, 2], mine["n"])]
    err_c = max(float(np.max(np.abs(a - b) / np.abs(a))) for a, b in pairs)
    # Sampled: Tustin K evaluated at the warped point vs ct.c2d.
    dt = 1.0 / rate
    fd = np.array([0.3, 6.0, 15.0, 100.0, 400.0])
    ptsd = pr.points(fd, sampled=True)
    k1, k2 = eval_k(theta, ptsd["xpow"])
    err_d = 0.0
    for kv, (nn, dd) in zip((k1, k2), ((n1, d1), (n2, d2))):
        kd = ct.c2d(ct.tf(nn, dd), dt, "tustin")
        ref_d = ct.frequency_response(kd, 2 * math.pi * fd).complex.reshape(-1)
        err_d = max(err_d, float(np.max(np.abs(ref_d - kv) / np.abs(ref_d))))
    # Stability: the char. polynomials' roots vs python-control's closed loops
    # (u = (K1 - K2) y + ..., so the loop is positive feedback of (K1 - K2) G).
    a, b = pr.decay_rates(theta)
    zinv = ct.tf([1.0], [1.0, 0.0], dt)
    kd = [ct.c2d(ct.tf(nn, dd), dt, "tustin") for nn, dd in ((n1, d1), (n2, d2))]
    cl_d = ct.feedback(ct.ss((kd[0] - kd[1]) * pr.G1d * zinv), 1, sign=1)
    rho_ct = float(np.max(np.abs(cl_d.poles())))
    return {
        "loop_max_rel_err": err_c,
        "tustin_max_rel_err": err_d,
        "max_re_pole_ct": float(np.max(cl.poles().real)),
        "max_re_pole_numpy": a,
        "spectral_radius_ct": rho_ct,
        "spectral_radius_numpy": math.exp(b / rate),
    }


def per_eval_cost(pr, theta, reps=20):
    """Seconds per full evaluation: numpy (used) vs ct.interconnect + frequency_response."""
    x = np.concatenate([theta, [1.0]])
    t0 = time.perf_counter()
    for _ in range(reps):
        pr.constraints(x)
    t_np = (time.perf_counter() - t0) / reps
    sys.path.insert(0, str(HERE))
    from python_control_freqresp import build_loop  # noqa: E402

    (n1, d1), (n2, d2) = to_tf(theta)
    wall = np.concatenate([g["w"] for k, g in pr.groups.items() if k != "b_def"])
    t0 = time.perf_counter()
    for _ in range(3):
        cl = build_loop(KS, (G1_NUM, G1_DEN), pr.zd, (n1, d1), (n2, d2))
        ct.frequency_response(cl, wall)
        cl.poles()
    t_ct = (time.perf_counter() - t0) / 3
    return {"numpy": t_np, "python_control_interconnect": t_ct}


GRIDS = {
    "e": (1e-4, W_E_HZ, 120),
    "u": (1e-4, W_U_HZ, 100),
    "d": (1e-4, 1e5, 250),
    "n": (W_N_HZ, 1e5, 150),
    "passivity": (1e-4, 1e5, 400),
    "b_def": (1e-3, None, 300),  # upper end: 0.9999 Nyquist
}


def grids_for(rate):
    g = dict(GRIDS)
    lo, _, n = g["b_def"]
    g["b_def"] = (lo, rate / 2.0 * 0.9999, n)
    return g


def start_point(pr, seed, i):
    rng = np.random.default_rng([seed, i])
    poles = np.exp(rng.uniform(-2.0, 2.0, 2 * ORDER))
    sign = -1.0  # sign of G1(0) = -279.4/1389
    draws = sign * rng.uniform(0.0, 1.0, NPAR)
    gain = 1.0
    for _ in range(40):
        theta = np.zeros(NPAR)
        for c in range(2):
            off = c * (2 * ORDER + 1)
            den = np.poly(-poles[c * ORDER : (c + 1) * ORDER])[::-1][:ORDER]  # lowest first
            theta[off + ORDER + 1 : off + 2 * ORDER + 1] = den
            for j in range(ORDER + 1):
                dj = den[j] if j < ORDER else 1.0
                theta[off + j] = gain * dj * draws[off + j]
        if pr.is_stable(theta):
            return theta
        gain *= 0.3
    return None


def run_start(job):
    zd, rate, continuous, seed, i, maxiter, ftol, npts = job
    t0 = time.perf_counter()
    pr = Problem(zd, rate, continuous, grids_for(rate))
    theta0 = start_point(pr, seed, i)
    if theta0 is None:
        return {"index": i, "ok": False, "message": "no stable start", "time_s": 0.0}
    x0 = np.concatenate([theta0, [pr.objective_peak(theta0) * 1.01]])
    jac_f = np.zeros(NPAR + 1)
    jac_f[-1] = 1.0
    bounds = [(None, None)] * NPAR + [(0.0, None)]  # t >= 0
    res = minimize(
        lambda x: x[-1],
        x0,
        jac=lambda x: jac_f,
        method="SLSQP",
        bounds=bounds,
        constraints=[{"type": "ineq", "fun": pr.constraints}],
        options={"maxiter": maxiter, "ftol": ftol},
    )
    c = pr.constraints(res.x)
    theta = res.x[:-1]
    chk = dense_check(zd, theta, rate, continuous, npts)
    return {
        "index": i,
        "ok": True,
        "status": int(res.status),
        "message": str(res.message),
        "nit": int(res.nit),
        "nfev": int(res.nfev),
        "t": float(res.x[-1]),
        "grid_violation": float(max(0.0, -np.min(c))),
        "dense": chk,
        "theta": theta.tolist(),
        "time_s": time.perf_counter() - t0,
    }


def best_of(results):
    ok = [r for r in results if r["ok"]]
    if not ok:
        return None
    feas = [r for r in ok if r["dense"]["feasible"]]
    if feas:
        return min(feas, key=lambda r: (r["dense"]["gamma_e"], r["index"]))
    return min(ok, key=lambda r: (r["dense"]["worst_ratio"], r["index"]))


def write_controller(path, zd, theta, info):
    (n1, d1), (n2, d2) = to_tf(theta)
    fmt = lambda v: "[" + ", ".join(repr(float(c)) for c in v) + "]"  # noqa: E731
    path.write_text(
        f'name = "peer SLSQP order:3, Zd = {zd} Ks ({info})"\n'
        f"zd_ratio = {zd}\n[k1]\nnum = {fmt(n1)}\nden = {fmt(d1)}\n"
        f"[k2]\nnum = {fmt(n2)}\nden = {fmt(d2)}\n"
    )


def finite(v):
    """JSON without Infinity/NaN: non-finite numbers become null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [finite(x) for x in v]
    return v


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--zd", type=float, nargs="+", default=[0.0, 0.3, 0.6, 0.9])
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--continuous", action="store_true",
                    help="drop the sampled-loop constraints (as sea-synth tune --continuous)")
    ap.add_argument("--maxiter", type=int, default=200, help="SLSQP iterations per start")
    ap.add_argument("--ftol", type=float, default=1e-8)
    ap.add_argument("--dense", type=int, default=20_000, help="points of the dense check")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs per case (median)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out-dir", type=Path, help="write zd-Z.toml controller files here")
    ap.add_argument("--out", type=Path, help="also write the JSON here")
    ap.add_argument("--check", type=Path, nargs="+", metavar="TOML",
                    help="only run the dense check on these controller files (any tool's)")
    args = ap.parse_args()

    if args.check:
        res = {}
        for f in args.check:
            zd, theta = read_controller(f)
            res[str(f)] = {"zd": zd, **dense_check(zd, theta, args.rate, args.continuous,
                                                    args.dense)}
        text = json.dumps(finite(res), indent=2)
        print(text)
        if args.out:
            args.out.write_text(text + "\n")
        return

    out = {
        "python": platform.python_version(),
        "control": ct.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "method": "scipy.optimize.minimize SLSQP, epigraph, 2-point finite-difference constraint Jacobian",
        "starts": args.starts,
        "seed": args.seed,
        "maxiter": args.maxiter,
        "ftol": args.ftol,
        "workers": args.workers,
        "continuous": args.continuous,
        "rate_hz": args.rate,
        "dense_points": args.dense,
        "grids_hz": {k: list(v) for k, v in grids_for(args.rate).items()
                     if not (args.continuous and k == "b_def")},
        "cases": [],
    }
    if args.out_dir:
        args.out_dir.mkdir(parents=True, exist_ok=True)
    ctx = mp.get_context("fork")
    with ctx.Pool(args.workers) as pool:
        pool.map(abs, range(args.workers))  # start the workers outside the timed runs
        for zd in args.zd:
            times = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                jobs = [(zd, args.rate, args.continuous, args.seed, i, args.maxiter,
                         args.ftol, args.dense) for i in range(args.starts)]
                results = pool.map(run_start, jobs, chunksize=1)
                best = best_of(results)
                times.append(time.perf_counter() - t0)
            case = {
                "zd": zd,
                "times_s": times,
                "time_median_s": float(np.median(times)),
                "gamma_1_paper": paper_gamma_1(zd),
                "starts": [{k: v for k, v in r.items() if k != "theta"} for r in results],
                "feasible_starts": sum(1 for r in results if r["ok"] and r["dense"]["feasible"]),
            }
            if best is None:
                case.update({"feasible": False, "gamma_e": None, "worst_ratio": math.inf})
            else:
                theta = np.array(best["theta"])
                d = best["dense"]
                case.update({
                    "best_start": best["index"],
                    "feasible": d["feasible"],
                    "gamma_e": d["gamma_e"],
                    "worst_ratio": d["worst_ratio"],
                    "dense": d,
                    "theta": best["theta"],
                    "controller": [{"num": n, "den": dd} for n, dd in to_tf(theta)],
                    "cross_check": cross_check(zd, theta, args.rate),
                    "per_eval_s": per_eval_cost(
                        Problem(zd, args.rate, args.continuous, grids_for(args.rate)), theta),
                })
                if args.out_dir:
                    f = args.out_dir / f"zd-{zd:g}.toml"
                    write_controller(f, zd, theta, f"start {best['index']}")
                    case["controller_file"] = str(f)
            out["cases"].append(case)
            print(f"peer zd={zd}: {case['time_median_s']:.2f} s, gamma_e {case['gamma_e']}, "
                  f"worst {case['worst_ratio']}, feasible {case['feasible']} "
                  f"({case['feasible_starts']}/{args.starts} starts)", file=sys.stderr)
    text = json.dumps(finite(out), indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()

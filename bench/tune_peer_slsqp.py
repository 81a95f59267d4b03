#!/usr/bin/env python3
"""Peer baseline for `sea-synth tune`: the same gridded synthesis problem solved the way
a user without MATLAB would, with python-control for the plant's responses and
`scipy.optimize.minimize(method="SLSQP")` over frequency-gridded constraints. Two
requirement profiles, as `sea-synth --profile`: `paper` (the default here; Section 3 on
the nominal plant) and `rig` (the default of `sea-synth`: a robust problem, below).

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

The rig profile (`--profile rig`: `Requirements::rig` in synth/src/requirements.rs, the
plants and sensors of synth/src/robust.rs, the targets as synth/src/tune/problem.rs
evaluates them) bounds |T_{phi u}| by gamma_2 = 0.8 x 44 = 35.2 rad/s instead, and
unless --continuous adds:

  - A plant family. A variant scales the drive, G1'(s) = g G1(s / a), delays the command
    by 1 or 2 samples, and has a spring k_s Ks that the loop does not see (the torque is
    measured with the file's Ks) but the hand feels: its loop's b_def is bounded by
    1.0 / k_s N s/m. The two sampled rows above (b_def, decay rate) hold on each vertex
    of the family (`PlantFamily::vertices`: g, a in {0.8, 1.25} and the centre
    sqrt(0.8 x 1.25) = 1, k_s = 1.25, each delay). As ours, the nominal plant comes
    first, and the centre with 1 sample of delay (the nominal drive) only tightens the
    nominal's bound to 1.0 / 1.25 = 0.8 N s/m: 10 sampled models, the 9 others on
    400 log pts each, 1e-3 Hz..0.9999 Nyquist. (Ours afterwards checks the dense family
    below and re-polishes its best result with a failing plant added, up to 3 rounds;
    the peer constrains the vertices only.)
  - The command noise: the RMS change of u = omega_d from one cycle to the next that the
    measurement errors of phi_h (handle encoder, 1 um resolution and 0.5 um RMS noise:
    sigma_h = sqrt(0.5^2 + 1/12) um / r) and of phi_m (2000 increments/rev through the
    14:1 gear: sigma_m = 2 pi / 28000 / sqrt(12) rad), white from sample to sample,
    cause through the nominal sampled loop, a discrete H2 norm:

        du_rms^2 = (1/pi) int_0^pi (sigma_h^2 |T_{e_h u}|^2 + sigma_m^2 |T_{e_m u}|^2)
                                   |1 - e^{-j theta}|^2 d theta,    theta = w T,

    taken as the mean over the 600 midpoints theta_i = (i + 1/2) pi / 600. The errors
    enter only the measurements (the columns e_h, e_m of problem.rs's plant_matrix), so
    T_{e_h u} = T_{phi u} and T_{e_m u} = Ks T_{n u} of the sampled loop. One row:

                 du_rms <= budget(Zd) (1 - 1e-3)
       budget(Zd) = 0.95 sqrt(0.5^2 - c^2) rad/s, c the RMS change per 1 ms cycle of the
       command (1 - Zd/Ks) dphi_h/dt on the paper's chirp (0-6 Hz, 1 rad, 10 s):
       0.4432 rad/s at 0.6 Ks (`rig_du_noise_budget`).

The rig's grids are denser than the paper's where its constraints bind: |T_{n tau}| on
300 points, each variant's b_def on 400. With 150 (the paper's) and 200 (ours, which
refines each grid peak; the peer cannot), the starts that converged ended 0.01-6 % over
those bounds between grid points by the dense check below: 0 of 8 feasible at 0 and at
0.6 Ks.

How the responses are evaluated: python-control builds G1 and W_e (`ct.tf`) and the
ZOH discretization of G1 (`ct.c2d(G1, 1/rate, "zoh")`), and `ct.frequency_response`
evaluates them once on every grid (they do not depend on the parameters); a family
variant's G1' is `ct.tf` of the scaled coefficients, discretized the same way, and a
delay of d samples divides its response by z^d. At each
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
(continuous) and of its sampled counterpart for each sampled model (degree 9 + its
delay), with `numpy.roots`. Under the rig profile an evaluation (5,082 rows) costs
2.5-4 ms, against 40-50 ms through `ct.interconnect` for the continuous loop alone.

Starts: `--starts` (default 5, as `sea-synth tune`) seeded random starts drawn like
ours: real poles log-uniform over a decade either side of 1000 rad/s, numerators with
the sign of G1(0) times uniform draws, the whole shrunk by 0.3 until both loops are
stable. The starts run on a multiprocessing pool of `--workers` processes (default: the
number of cores, as ours uses). The best start is the feasible one (by the dense check
below) with the least weighted error peak, else the one with the least worst ratio.

Independent check (dense grids, not the optimization grids): each band is re-evaluated
on `--dense` (default 20,000) log-spaced points (bands that start at 0 start at 1e-5 Hz,
infinite ones end at 1e6 Hz; the sampled loop from 1e-3 Hz to 0.9999 Nyquist), and:

    gamma_e       = max |W_e T_{phi e}| on [0, 6 Hz]        (the objective, unweighted by gamma_1)
    error_unweighted = max |T_{phi e}| on [0, 6 Hz]
    ratio_u, _d, _n = max |T| / bound on the band (the profile's gamma_2)
    ratio_passivity = max |(Zbar - 1)/(Zbar + 1)| over all w (the scattering peak, as
                    `sea-synth analyze`; > 1 exactly where Re Zbar < 0), also min Re Zbar
    ratio_b_def   = b_def / 1.0 N s/m, b_def = max(0, -min Re Zbar_d) / r^2 (the nominal
                    sampled loop, also its spectral radius; not with --continuous)
  and under the rig profile (not with --continuous):
    ratio_noise   = du_rms / budget(Zd), du_rms by the integral above on --dense
                    midpoints (also the RMS of u itself and the handle encoder's share of
                    du_rms; the exact Lyapunov value is in the result's cross_check)
    ratio_family  = the worst plant's b_def / 1.0 N s/m over the 98 plants of
                    `PlantFamily::dense` (g, a on a geometric 7 x 7 grid of [0.8, 1.25],
                    k_s = 1.25, 1 and 2 samples of delay): each plant's spectral radius
                    (roots of its characteristic polynomial) and b_def = k_s max(0, -min
                    Re Zbar_d) / r^2 on the sampled grid; the worst plant as `sea-synth
                    analyze` picks it (an unstable one first, then the larger b_def), also
                    the largest spectral radius and the number of failing plants
  and
    worst_ratio   = max of the ratios above, infinity when the continuous loop, the
                    nominal sampled loop or a family plant's is unstable
    feasible      = stable, ratio_passivity <= 1 + 1e-6, the gain ratios <= 1,
                    b_def <= 1.0 + 1e-3 N s/m (the tolerances of `sea-synth analyze`);
                    under the rig profile also du_rms <= budget and every family plant
                    stable with b_def <= 1.0 + 1e-3 N s/m
The rig's check costs about 0.6 s per start (1.3 s the first time in a process), inside
the timed run as the paper's 0.3 s is.

Each result is also written as a controller file (`--out-dir`, `zd-Z.toml`) that
`sea-synth analyze` reads, so the same exact analysis can score both tools.
`--check FILE... --sea-synth BIN` runs the dense check on any tool's controller files
and, with BIN, `BIN analyze FILE --json --rate RATE --profile PROFILE` beside it: each
figure both ways and their relative difference ("analyze" in the JSON, a table on
stderr). Under the rig profile, for controllers/tuned-order3-{0,0.3,0.6,0.9}.toml and
four rig results of the peer: du_rms, u_rms and the spectral radii (nominal, the family's
largest, and of the plant analyze finds worst) agree to 4e-9 or better, b_def (nominal,
the family's worst) to 7e-5 (a grid's minimum against analyze's refined one), the gain
ratios to 2e-5; gamma_e to 2e-9 but for one peer result at 0 Ks, where analyze's
0.0295454 at the 6 Hz band edge is 1.6e-4 below the 0.0295501 of an interior maximum
at 2.15 Hz (python-control's own loop gives that value too).

Prints one JSON object. Needs `pip install control numpy scipy` (bench/run-tune does it).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import multiprocessing as mp
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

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
# The rig profile (synth/src/requirements.rs, synth/src/robust.rs).
RIG_GAMMA_2_SHARE = 0.8
MAX_DU_RMS = 0.5  # rad/s per cycle, noise and the chirp's own command together
RIG_RATE_HZ = 1000.0  # the rate the noise budget is set at
RIG_DU_NOISE_SHARE = 0.95  # of the noise allowance; requirements.rs::RIG_DU_NOISE_SHARE
CHIRP_F1_HZ, CHIRP_AMPLITUDE, CHIRP_DURATION_S = 6.0, 1.0, 10.0  # from 0 Hz
GEAR_RATIO = 14.0
HANDLE_RESOLUTION_UM, HANDLE_NOISE_UM, MOTOR_INCREMENTS_PER_REV = 1.0, 0.5, 2000.0
SIGMA_H = math.sqrt(HANDLE_NOISE_UM**2 + HANDLE_RESOLUTION_UM**2 / 12) * 1e-6 / R_WINCH
SIGMA_M = 2 * math.pi / (MOTOR_INCREMENTS_PER_REV * GEAR_RATIO) / math.sqrt(12)
FAMILY_GAIN = FAMILY_SPEED = FAMILY_SPRING = (0.8, 1.25)
FAMILY_DELAYS = (1, 2)
FAMILY_CHECK_POINTS = 7


class Variant(NamedTuple):
    """One plant of the family: G1'(s) = gain G1(s / speed), the true spring over Ks,
    the command delay in samples (robust.rs::PlantVariant)."""

    gain: float
    speed: float
    spring: float
    delay: int


NOMINAL = Variant(1.0, 1.0, 1.0, 1)


def with_delays(points):
    return tuple(Variant(g, a, FAMILY_SPRING[1], d) for d in FAMILY_DELAYS for g, a in points)


def family_vertices():
    """The centre and corners of the gain-speed box, each delay (PlantFamily::vertices)."""
    mid = math.sqrt(FAMILY_GAIN[0] * FAMILY_GAIN[1]), math.sqrt(FAMILY_SPEED[0] * FAMILY_SPEED[1])
    return with_delays([mid] + [(g, a) for g in FAMILY_GAIN for a in FAMILY_SPEED])


def family_dense(n=FAMILY_CHECK_POINTS):
    """The geometric n x n grid of the box, each delay (PlantFamily::dense)."""
    def axis(r):
        return [r[0] * (r[1] / r[0]) ** (i / (n - 1)) for i in range(n)]

    return with_delays([(g, a) for g in axis(FAMILY_GAIN) for a in axis(FAMILY_SPEED)])


def rig_du_noise_budget(zd):
    """The command-noise bound, rad/s RMS per cycle (requirements.rs::rig_du_noise_budget):
    RIG_DU_NOISE_SHARE of what the paper's chirp leaves of MAX_DU_RMS at RIG_RATE_HZ."""
    dt = 1.0 / RIG_RATE_HZ
    t = np.arange(int(CHIRP_DURATION_S / dt)) * dt
    f = CHIRP_F1_HZ * t / CHIRP_DURATION_S
    phase = math.pi * CHIRP_F1_HZ * t * t / CHIRP_DURATION_S
    rate = CHIRP_AMPLITUDE * np.cos(phase) * 2 * math.pi * f
    du = abs(1.0 - zd) * np.diff(rate)
    c2 = float(np.sum(du * du)) / len(du)
    return RIG_DU_NOISE_SHARE * math.sqrt(max(MAX_DU_RMS**2 - c2, 0.0))


class Requirements(NamedTuple):
    """What a profile asks beyond the paper's fixed bounds."""

    gamma_2: float
    noise_bound: float | None  # rad/s RMS per cycle; None: not bounded
    vertices: tuple  # the family's plants the tuning constrains (besides the nominal)
    family: tuple  # the family's plants of the dense check


def requirements(profile, zd):
    if profile == "paper":
        return Requirements(GAMMA_2, None, (), ())
    return Requirements(RIG_GAMMA_2_SHARE * GAMMA_2, rig_du_noise_budget(zd),
                        family_vertices(), family_dense())


@functools.lru_cache(maxsize=None)
def sampled_model(variant, dt):
    """One sampled plant: the variant's G1 under ZOH with its command delay, and the
    bound on its loop's b_def (robust.rs::PlantVariant::felt_damping_limit)."""
    n = len(G1_DEN) - 1

    def scaled(c, extra):  # the coefficient of s^k times speed^(n - k)
        deg = len(c) - 1
        return [v * extra * variant.speed ** (n - (deg - i)) for i, v in enumerate(c)]

    g1d = ct.c2d(ct.tf(scaled(G1_NUM, variant.gain), scaled(G1_DEN, 1.0)), dt, "zoh")
    nd, dd = ct.tfdata(g1d)
    return {
        "variant": variant,
        "g1d": g1d,
        "num": np.trim_zeros(np.asarray(nd[0][0], float), "f"),
        # z^delay D_Gd: the command delay.
        "den": np.concatenate([np.asarray(dd[0][0], float), np.zeros(variant.delay)]),
        "limit": MIN_ENV_DAMPING / variant.spring,
    }


def tuning_models(vertices, dt):
    """The sampled plants the tuning constrains, nominal first; a vertex of the nominal
    drive and delay only tightens the nominal's b_def bound by its spring factor
    (tune/problem.rs::Problem::new)."""
    plants = [NOMINAL]
    for v in vertices:
        if v._replace(spring=NOMINAL.spring) == NOMINAL:
            plants[0] = plants[0]._replace(spring=max(plants[0].spring, v.spring))
        else:
            plants.append(v)
    return [sampled_model(v, dt) for v in plants]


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
    """The gridded problem for one stiffness and profile: plant responses precomputed
    with python-control, controller evaluated with numpy."""

    def __init__(self, zd, rate, continuous, grids, profile="paper"):
        self.zd = zd
        self.zdk = zd * KS
        self.scale = paper_gamma_1(zd)
        self.req = requirements(profile, zd)
        self.rate = rate
        self.dt = 1.0 / rate
        self.G1 = ct.tf(G1_NUM, G1_DEN)
        self.We = ct.tf(WE_NUM, WE_DEN)
        # The sampled plants constrained, nominal first (none when continuous).
        self.models = [] if continuous else tuning_models(self.req.vertices, self.dt)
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
        # The continuous groups by name; the sampled b_def groups, one per model; the
        # command-noise integral's points on the nominal sampled loop. Without grids
        # ({}), an evaluator only (the dense check's).
        self.groups = {}
        self.sampled_groups = []
        self.noise_pts = None
        for name, (lo, hi, npts) in grids.items():
            if name not in SAMPLED_GRIDS:
                self.groups[name] = self.points(log_grid_hz(lo, hi, npts))
        if grids and self.models:
            for i, m in enumerate(self.models):
                lo, hi, npts = grids["b_def" if i == 0 else "b_def_variant"]
                self.sampled_groups.append((m, self.points(log_grid_hz(lo, hi, npts), m)))
            if self.req.noise_bound is not None:
                self.noise_pts = self.noise_points(grids["noise"][2], self.models[0])

    def points(self, f_hz, model=None):
        """The plant's response and the powers of x at f_hz: of the continuous loop, or
        of a sampled model's (ZOH G1 and its command delay, Tustin's warped point)."""
        w = 2 * math.pi * np.asarray(f_hz, float)
        if model is not None:
            g = self.sampled_response(w, model)
            s = 1j * (2.0 / self.dt) * np.tan(w * self.dt / 2.0)  # Tustin's warped point
            we = np.ones_like(g)
        else:
            g = np.array(ct.frequency_response(self.G1, w).complex).reshape(-1)
            we = np.array(ct.frequency_response(self.We, w).complex).reshape(-1)
            s = 1j * w
        x = s / W_S
        xpow = np.stack([np.ones_like(x), x, x * x, x * x * x], axis=1)
        return {"w": w, "g": g, "we": we, "xpow": xpow}

    def sampled_response(self, w, model):
        """G1d'(e^{j w dt}) z^-delay of a sampled model at w, rad/s."""
        z = np.exp(1j * w * self.dt)
        g = np.array(ct.frequency_response(model["g1d"], w).complex).reshape(-1)
        return g / z ** model["variant"].delay

    def noise_points(self, npts, model):
        """Midpoints of a uniform grid in w dt over (0, pi) on a sampled model: the
        discrete H2 integral (1/pi) int_0^pi |T|^2 d(w dt) as a mean."""
        theta = (np.arange(npts) + 0.5) * math.pi / npts
        return self.points(theta / (2 * math.pi * self.dt), model)

    def transfers(self, theta, pts, which, k=None):
        """The loop's responses at pts; k: K1, K2 at pts when already evaluated."""
        k1, k2 = eval_k(theta, pts["xpow"]) if k is None else k
        g = pts["g"]
        kdiff = k1 - k2
        m = 1.0 / (1.0 - kdiff * g)
        out = {}
        if which & {"e", "e_unweighted", "u", "tau", "zbar"}:
            kyi = -KS * k1 + (KS - self.zdk) * k2  # K P_y,phi
            if which & {"e", "e_unweighted"}:
                e = (KS - self.zdk) - g * m * kyi
                out["e"] = pts["we"] * e
                out["e_unweighted"] = e
            if "u" in which:
                out["u"] = m * kyi
            if "zbar" in which:
                tau = -KS + g * m * kyi
                out["zbar"] = -tau / (1j * pts["w"])
        if "d" in which:
            out["d"] = g * m
        if "n" in which:
            out["n"] = g * m * kdiff
        if "nu" in which:
            out["nu"] = m * kdiff
        return out

    def command_noise(self, theta, pts):
        """(u, du, du of the handle encoder alone), rad/s RMS, from the measurement errors
        e_h, e_m (SIGMA_H, SIGMA_M rad RMS, white) through the sampled loop at the
        midpoints pts (`noise_points`); du is the change per cycle, |1 - z^-1|^2 =
        2 - 2 cos(w dt). The errors enter only the measurements (tune/problem.rs's
        plant_matrix): e_h as phi_h does (y: -Ks, tau_d - y: Ks - Zd), so T_{e_h u} =
        T_{phi_h u}; e_m as Ks n (y: Ks, tau_d - y: -Ks), so T_{e_m u} = Ks T_{n u}."""
        t = self.transfers(theta, pts, {"u", "nu"})
        p_h = SIGMA_H**2 * np.abs(t["u"]) ** 2
        p_m = SIGMA_M**2 * np.abs(KS * t["nu"]) ** 2
        diff = 2.0 - 2.0 * np.cos(pts["w"] * self.dt)
        return (math.sqrt(float(np.mean(p_h + p_m))),
                math.sqrt(float(np.mean((p_h + p_m) * diff))),
                math.sqrt(float(np.mean(p_h * diff))))

    # Stability ---------------------------------------------------------------
    def polys(self, theta):
        """K1, K2 as descending polynomials in x: (N1, D1, N2, D2)."""
        (n1, d1), (n2, d2) = split(theta)
        return (np.asarray(n1)[::-1] * G_S, np.concatenate([[1.0], np.asarray(d1)[::-1]]),
                np.asarray(n2)[::-1] * G_S, np.concatenate([[1.0], np.asarray(d2)[::-1]]))

    def char_poly(self, theta):
        """The continuous loop's characteristic polynomial, in x."""
        N1, D1, N2, D2 = self.polys(theta)
        conv = np.convolve
        return psub(conv(self.g1_den_x, conv(D1, D2)),
                    conv(self.g1_num_x, psub(conv(N1, D2), conv(N2, D1))))

    def sampled_char_poly(self, theta, model):
        """A sampled model's characteristic polynomial, in z (degree 9 + its delay)."""
        # Tustin, x = k (z - 1)/(z + 1), through by (z + 1)^3: a fixed linear map.
        N1z, D1z, N2z, D2z = (p @ self.tustin for p in self.polys(theta))
        conv = np.convolve
        return psub(conv(model["den"], conv(D1z, D2z)),
                    conv(model["num"], psub(conv(N1z, D2z), conv(N2z, D1z))))

    def spectral_radius(self, theta, model):
        return float(np.max(np.abs(np.roots(self.sampled_char_poly(theta, model)))))

    def decay_rates(self, theta):
        """(continuous max Re p, [ln max|z| * rate of each sampled model]), rad/s."""
        inf = (math.inf, [math.inf] * len(self.models))
        if not np.all(np.isfinite(theta)):
            return inf
        try:
            a = float(np.max(np.roots(self.char_poly(theta)).real)) * W_S
            b = [math.log(max(self.spectral_radius(theta, m), 1e-300)) * self.rate
                 for m in self.models]
        except (np.linalg.LinAlgError, ValueError):
            return inf
        return a, b

    def is_stable(self, theta):
        a, b = self.decay_rates(theta)
        return a < 0 and all(v < 0 for v in b)

    # The SLSQP functions -----------------------------------------------------
    def constraints(self, x):
        """The vector c(x) >= 0 of the epigraph problem."""
        theta, t = x[:-1], x[-1]
        gr = self.groups
        rows = []
        e = self.transfers(theta, gr["e"], {"e"})["e"]
        rows.append(t - np.abs(e) / self.scale)
        u = self.transfers(theta, gr["u"], {"u"})["u"]
        rows.append(1.0 - np.abs(u) / (self.req.gamma_2 * (1 - BOUND_MARGIN)))
        d = self.transfers(theta, gr["d"], {"d"})["d"]
        rows.append(1.0 - np.abs(d) / (GAMMA_3 * (1 - BOUND_MARGIN)))
        n = self.transfers(theta, gr["n"], {"n"})["n"]
        rows.append(1.0 - np.abs(n) / (GAMMA_5 * (1 - BOUND_MARGIN)))
        zb = self.transfers(theta, gr["passivity"], {"zbar"})["zbar"]
        rows.append(np.arcsinh((zb.real / R2 + PASSIVITY_SLACK) / 1e-3))
        a, b = self.decay_rates(theta)
        rows.append(np.array([(-a - STABILITY_MARGIN) / 10.0]))
        for (m, pts), bm in zip(self.sampled_groups, b):
            zbd = self.transfers(theta, pts, {"zbar"})["zbar"]
            limit = m["limit"] * (1 - BOUND_MARGIN)
            rows.append(np.arcsinh((zbd.real / R2 + limit) / limit))
            rows.append(np.array([(-bm - STABILITY_MARGIN) / 10.0]))
        if self.noise_pts is not None:
            du = self.command_noise(theta, self.noise_pts)[1]
            rows.append(np.array([1.0 - du / (self.req.noise_bound * (1 - BOUND_MARGIN))]))
        c = np.concatenate(rows)
        c = np.where(np.isfinite(c), c, -1e6)
        if not (a < 0 and all(v < 0 for v in b)):
            # Unstable: the frequency rows mean nothing; make the step look much worse
            # so that SLSQP's line search (an L1 merit) rejects it.
            c = c - UNSTABLE_PENALTY
        return c

    def objective_peak(self, theta):
        e = self.transfers(theta, self.groups["e"], {"e"})["e"]
        return float(np.max(np.abs(e)) / self.scale)


def sampled_check(pr, theta, model, base, k):
    """(spectral radius, b_def N s/m as the hand feels it (times the spring factor), its
    frequency Hz) of one sampled model, b_def on the grid of base (points of a sampled
    model: the Tustin points, shared) with K1, K2 there already evaluated (k)."""
    rho = pr.spectral_radius(theta, model)
    pts = dict(base, g=pr.sampled_response(base["w"], model))
    re = pr.transfers(theta, pts, {"zbar"}, k)["zbar"].real
    i = int(np.argmin(re))
    bdef = max(0.0, -float(re[i])) / R2 * model["variant"].spring
    return rho, bdef, float(pts["w"][i] / (2 * math.pi))


def sampled_grid_hz(rate, npts):
    """The dense check's grid of the sampled loops, Hz."""
    return log_grid_hz(1e-3, rate / 2.0 * 0.9999, npts)


def plant_check(zd, theta, rate, variant, npts):
    """`sampled_check` of one plant on the dense check's grid."""
    pr = Problem(zd, rate, False, {})
    model = sampled_model(variant, pr.dt)
    base = pr.points(sampled_grid_hz(rate, npts), model)
    return sampled_check(pr, theta, model, base, eval_k(theta, base["xpow"]))


def dense_check(zd, theta, rate, continuous, npts, profile="paper"):
    """The independent evaluation on dense grids (see the module docs)."""
    pr = Problem(zd, rate, continuous, {}, profile)
    req = pr.req
    out = {}
    a = pr.decay_rates(theta)[0]
    out["max_re_pole_rad_s"] = a
    out["stable"] = bool(a < 0)

    def peak(f_lo, f_hi, key, scale=1.0):
        pts = pr.points(log_grid_hz(f_lo, f_hi, npts))
        v = np.abs(pr.transfers(theta, pts, {key})[key]) / scale
        i = int(np.argmax(v))
        return float(v[i]), float(pts["w"][i] / (2 * math.pi))

    out["gamma_e"], out["gamma_e_hz"] = peak(1e-5, W_E_HZ, "e")
    out["error_unweighted"], _ = peak(1e-5, W_E_HZ, "e_unweighted")
    out["ratio_u"], _ = peak(1e-5, W_U_HZ, "u", req.gamma_2)
    out["ratio_d"], _ = peak(1e-5, 1e6, "d", GAMMA_3)
    out["ratio_n"], _ = peak(W_N_HZ, 1e6, "n", GAMMA_5)
    pts = pr.points(log_grid_hz(1e-5, 1e6, npts))
    zb = pr.transfers(theta, pts, {"zbar"})["zbar"]
    out["ratio_passivity"] = float(np.max(np.abs((zb - 1) / (zb + 1))))
    out["min_re_zbar"] = float(np.min(zb.real))
    ratios = [out["ratio_passivity"], out["ratio_u"], out["ratio_d"], out["ratio_n"]]
    feasible = (
        out["stable"]
        and out["ratio_passivity"] <= 1 + PASSIVITY_TOL
        and max(out["ratio_u"], out["ratio_d"], out["ratio_n"]) <= 1.0
    )
    stable_all = out["stable"]
    if not continuous:
        nominal = sampled_model(NOMINAL, pr.dt)
        base = pr.points(sampled_grid_hz(rate, npts), nominal)
        k = eval_k(theta, base["xpow"])
        rho, bdef, _ = sampled_check(pr, theta, nominal, base, k)
        sampled_stable = rho < 1.0
        out["sampled_decay_rad_s"] = math.log(max(rho, 1e-300)) * rate
        out["spectral_radius"] = rho
        out["b_def_n_s_per_m"] = bdef
        out["ratio_b_def"] = bdef / MIN_ENV_DAMPING
        out["sampled_stable"] = bool(sampled_stable)
        ratios.append(out["ratio_b_def"])
        feasible = feasible and sampled_stable and bdef <= MIN_ENV_DAMPING + DAMPING_TOL
        stable_all = stable_all and sampled_stable
        if req.noise_bound is not None:
            u, du, du_h = (pr.command_noise(theta, pr.noise_points(npts, nominal))
                           if sampled_stable else (math.inf,) * 3)
            out["noise_u_rms_rad_s"] = u
            out["noise_du_rms_rad_s"] = du
            out["noise_du_rms_handle_rad_s"] = du_h
            out["noise_bound_rad_s"] = req.noise_bound
            out["ratio_noise"] = du / req.noise_bound
            ratios.append(out["ratio_noise"])
            feasible = feasible and du <= req.noise_bound
        if req.family:
            checks = [(v, *sampled_check(pr, theta, sampled_model(v, pr.dt), base, k))
                      for v in req.family]
            ok = [rho < 1.0 and bdef <= MIN_ENV_DAMPING + DAMPING_TOL
                  for _, rho, bdef, _ in checks]
            # The worst plant as sea-synth analyze picks it: an unstable one first, then
            # the larger deficit, then the larger spectral radius.
            v, rho, bdef, f = max(checks, key=lambda c: (c[2] if c[1] < 1.0 else math.inf, c[1]))
            out["family_plants"] = len(checks)
            out["family_failing"] = ok.count(False)
            out["family_worst"] = v._asdict()
            out["family_worst_stable"] = bool(rho < 1.0)
            out["family_worst_spectral_radius"] = rho
            out["family_worst_b_def_n_s_per_m"] = bdef
            out["family_worst_b_def_hz"] = f
            out["family_max_spectral_radius"] = max(c[1] for c in checks)
            out["family_ok"] = all(ok)
            out["ratio_family"] = bdef / MIN_ENV_DAMPING
            ratios.append(out["ratio_family"])
            feasible = feasible and all(ok)
            stable_all = stable_all and all(c[1] < 1.0 for c in checks)
    out["worst_ratio"] = float(max(ratios)) if stable_all else math.inf
    out["feasible"] = bool(feasible)
    return out


def noise_lyapunov(zd, theta, rate):
    """(u, du) rad/s RMS of the command noise, exactly: python-control's sampled loop
    from the two measurement errors (ct.interconnect of ct.c2d's blocks) and the discrete
    Lyapunov equation (scipy.linalg.solve_discrete_lyapunov), as robust.rs computes it."""
    from scipy.linalg import solve_discrete_lyapunov

    dt = 1.0 / rate
    zdk = zd * KS
    (n1, d1), (n2, d2) = to_tf(theta)

    def gain(k, inp, out):
        return ct.ss([], [], [], [[k]], inputs=inp, outputs=out, dt=dt)

    path = ct.c2d(ct.tf(G1_NUM, G1_DEN), dt, "zoh") * ct.tf([1.0], [1.0, 0.0], dt)
    blocks = [
        ct.ss(path, inputs="u", outputs="g", name="G1"),
        ct.ss(ct.c2d(ct.tf(n1, d1), dt, "tustin"), inputs="y", outputs="u1", name="K1"),
        ct.ss(ct.c2d(ct.tf(n2, d2), dt, "tustin"), inputs="e_m", outputs="u2", name="K2"),
        ct.ss(ct.tf([1.0, -1.0], [1.0, 0.0], dt), inputs="u", outputs="du", name="diff"),
        # phi_h = 0: the measured tau_h = Ks (phi_m + e_m - phi_h - e_h), tau_d = -Zd e_h.
        gain(-KS, "e_h", "y_h"), gain(KS, "e_mot", "y_m"), gain(-zdk, "e_h", "tau_d"),
        ct.summing_junction(["g", "y_h", "y_m"], "y", name="sum_y", dt=dt),
        ct.summing_junction(["tau_d", "-y"], "e_m", name="sum_em", dt=dt),
        ct.summing_junction(["u1", "u2"], "u", name="sum_u", dt=dt),
    ]
    cl = ct.interconnect(blocks, inputs=["e_h", "e_mot"], outputs=["u", "du"], dt=dt)
    sigma = np.diag([SIGMA_H, SIGMA_M])
    b, d = cl.B @ sigma, cl.D @ sigma
    p = solve_discrete_lyapunov(cl.A, b @ b.T)
    var = np.diag(cl.C @ p @ cl.C.T + d @ d.T)
    return float(math.sqrt(var[0])), float(math.sqrt(var[1]))


def cross_check(zd, theta, rate, profile="paper"):
    """The numpy loop against python-control's own: ct.interconnect of the same blocks
    (bench/python_control_freqresp.py::build_loop) and ct.c2d(K, T, 'tustin'); under the
    rig profile also the command-noise integral against its exact value."""
    sys.path.insert(0, str(HERE))
    from python_control_freqresp import build_loop  # noqa: E402

    (n1, d1), (n2, d2) = to_tf(theta)
    cl = build_loop(KS, (G1_NUM, G1_DEN), zd, (n1, d1), (n2, d2))
    f = np.array([0.01, 0.3, 3.0, 6.0, 12.0, 20.0, 100.0, 400.0])
    w = 2 * math.pi * f
    pr = Problem(zd, rate, False, {}, profile)
    pts = pr.points(f)
    mine = pr.transfers(theta, pts, {"zbar", "u", "d", "n"})
    ref = ct.frequency_response(cl, w, squeeze=False).complex  # [out, in, freq]
    pairs = [(-ref[0, 0] / (1j * w), mine["zbar"]), (ref[2, 0], mine["u"]),
             (ref[0, 1], mine["d"]), (ref[0, 2], mine["n"])]
    err_c = max(float(np.max(np.abs(a - b) / np.abs(a))) for a, b in pairs)
    # Sampled: Tustin K evaluated at the warped point vs ct.c2d.
    dt = 1.0 / rate
    nominal = sampled_model(NOMINAL, dt)
    fd = np.array([0.3, 6.0, 15.0, 100.0, 400.0])
    ptsd = pr.points(fd, nominal)
    k1, k2 = eval_k(theta, ptsd["xpow"])
    err_d = 0.0
    for kv, (nn, dd) in zip((k1, k2), ((n1, d1), (n2, d2))):
        kd = ct.c2d(ct.tf(nn, dd), dt, "tustin")
        ref_d = ct.frequency_response(kd, 2 * math.pi * fd).complex.reshape(-1)
        err_d = max(err_d, float(np.max(np.abs(ref_d - kv) / np.abs(ref_d))))
    # Stability: the char. polynomials' roots vs python-control's closed loops
    # (u = (K1 - K2) y + ..., so the loop is positive feedback of (K1 - K2) G).
    zinv = ct.tf([1.0], [1.0, 0.0], dt)
    kd = [ct.c2d(ct.tf(nn, dd), dt, "tustin") for nn, dd in ((n1, d1), (n2, d2))]
    cl_d = ct.feedback(ct.ss((kd[0] - kd[1]) * nominal["g1d"] * zinv), 1, sign=1)
    out = {
        "loop_max_rel_err": err_c,
        "tustin_max_rel_err": err_d,
        "max_re_pole_ct": float(np.max(cl.poles().real)),
        "max_re_pole_numpy": pr.decay_rates(theta)[0],
        "spectral_radius_ct": float(np.max(np.abs(cl_d.poles()))),
        "spectral_radius_numpy": pr.spectral_radius(theta, nominal),
    }
    if pr.req.noise_bound is not None:
        grid = pr.command_noise(theta, pr.noise_points(RIG_GRIDS["noise"][2], nominal))
        exact = noise_lyapunov(zd, theta, rate)
        out.update({
            "noise_du_rms_grid": grid[1],
            "noise_du_rms_lyapunov_ct": exact[1],
            "noise_u_rms_grid": grid[0],
            "noise_u_rms_lyapunov_ct": exact[0],
        })
    return out


def compare_with_analyze(binary, path, rate, profile, chk, theta, npts):
    """`sea-synth analyze`'s figures beside the dense check's chk (of theta, on npts
    points), each [peer, analyze, |peer / analyze - 1|], and the two verdicts (analyze's
    `ok` also asks e <= gamma_1 and a non-negative DC stiffness, which the dense check
    does not). The worst family plant's own figures are the peer's for the plant analyze
    picked: where two plants sit at the bound the two may pick different ones."""
    cmd = [binary, "analyze", str(path), "--json", "--rate", repr(rate), "--profile", profile]
    run = subprocess.run(cmd, capture_output=True, text=True)
    if not run.stdout.strip():
        raise RuntimeError(f"{' '.join(cmd)}: exit {run.returncode}: {run.stderr.strip()}")
    a = json.loads(run.stdout)
    specs = {s["name"]: s for s in a["specs"]}
    pairs = {
        "gamma_e": (chk["gamma_e"], specs["e"]["peak"]),
        "error_unweighted": (chk["error_unweighted"], a["error_peak_unweighted"]),
        "ratio_passivity": (chk["ratio_passivity"], specs["passivity"]["peak"]),
    }
    for k in ("u", "d", "n"):
        pairs[f"ratio_{k}"] = (chk[f"ratio_{k}"], specs[k]["peak"] / specs[k]["bound"])
    if "spectral_radius" in chk:
        sm = a["sampled"]
        pairs["spectral_radius"] = (chk["spectral_radius"], sm["spectral_radius"])
        pairs["b_def_n_s_per_m"] = (chk["b_def_n_s_per_m"], sm["b_def_n_s_per_m"])
    noise = (a.get("command_noise") or {}).get("noise")
    if "noise_du_rms_rad_s" in chk and noise:
        pairs["noise_du_rms_rad_s"] = (chk["noise_du_rms_rad_s"], noise["du_rms_rad_s"])
        pairs["noise_u_rms_rad_s"] = (chk["noise_u_rms_rad_s"], noise["u_rms_rad_s"])
        pairs["noise_du_rms_handle_rad_s"] = (chk["noise_du_rms_handle_rad_s"],
                                              noise["du_rms_handle_rad_s"])
    fam = a.get("family")
    if "family_plants" in chk and fam:
        w, v = fam["worst_report"], fam["worst"]
        worst = Variant(v["gain"], v["speed"], v["spring"], v["delay_samples"])
        rho, bdef, _ = plant_check(chk["zd"], theta, rate, worst, npts)
        pairs["family_worst_b_def_n_s_per_m"] = (chk["family_worst_b_def_n_s_per_m"],
                                                 w["b_def_n_s_per_m"])
        pairs["family_max_spectral_radius"] = (chk["family_max_spectral_radius"],
                                               fam["max_spectral_radius"])
        pairs["analyze_worst_plant_b_def_n_s_per_m"] = (bdef, w["b_def_n_s_per_m"])
        pairs["analyze_worst_plant_spectral_radius"] = (rho, w["spectral_radius"])
    figures = {k: [p, q, abs(p / q - 1.0) if q else abs(p)] for k, (p, q) in pairs.items()}
    out = {
        "command": " ".join(cmd),
        "figures": figures,
        "max_rel_diff": max(v[2] for v in figures.values()),
        "feasible_peer": chk["feasible"],
        "ok_analyze": bool(a["ok"]),
    }
    if "family_plants" in chk and fam:
        out["family_worst_peer"] = chk["family_worst"]
        out["family_worst_analyze"] = worst._asdict()
        out["family_failing_peer_analyze"] = [chk["family_failing"], fam["failing"]]
    return out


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
    wall = np.concatenate([g["w"] for g in pr.groups.values()])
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
    "b_def": (1e-3, None, 300),  # the nominal sampled loop; upper end: 0.9999 Nyquist
}
# The rig profile's: a denser n grid, b_def of each other plant of the family, and the
# command-noise integral (midpoints in w dt over (0, pi), i.e. 0 to Nyquist).
RIG_GRIDS = {
    "n": (W_N_HZ, 1e5, 300),
    "b_def_variant": (1e-3, None, 400),
    "noise": (0.0, None, 600),
}
SAMPLED_GRIDS = ("b_def", "b_def_variant", "noise")


def grids_for(rate, profile, continuous):
    """The optimization grids of a profile, Hz, upper ends filled in."""
    g = dict(GRIDS, **(RIG_GRIDS if profile == "rig" else {}))
    if continuous:
        return {k: v for k, v in g.items() if k not in SAMPLED_GRIDS}
    for k in SAMPLED_GRIDS:
        if k in g:
            lo, _, n = g[k]
            g[k] = (lo, rate / 2.0 * (1.0 if k == "noise" else 0.9999), n)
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
    zd, rate, continuous, profile, seed, i, maxiter, ftol, npts = job
    t0 = time.perf_counter()
    pr = Problem(zd, rate, continuous, grids_for(rate, profile, continuous), profile)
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
    chk = dense_check(zd, theta, rate, continuous, npts, profile)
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
    ap.add_argument("--starts", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--profile", choices=["paper", "rig"], default="paper",
                    help="requirement profile, as sea-synth's --profile (default paper)")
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
    ap.add_argument("--sea-synth", metavar="BIN",
                    help="with --check: also run `BIN analyze FILE --json --rate RATE "
                         "--profile PROFILE` and report its figures beside the check's")
    args = ap.parse_args()

    if args.check:
        res = {}
        for f in args.check:
            zd, theta = read_controller(f)
            chk = {"zd": zd, **dense_check(zd, theta, args.rate, args.continuous, args.dense,
                                           args.profile)}
            res[str(f)] = chk
            if args.sea_synth:
                cmp = compare_with_analyze(args.sea_synth, f, args.rate, args.profile, chk,
                                           theta, args.dense)
                chk["analyze"] = cmp
                print(f"check {f} against sea-synth analyze (peer, analyze, rel. diff.):",
                      *(f"  {k:36s} {v[0]:.9g}  {v[1]:.9g}  {v[2]:.1e}"
                        for k, v in cmp["figures"].items()),
                      f"  feasible: peer {cmp['feasible_peer']}, analyze {cmp['ok_analyze']}",
                      sep="\n", file=sys.stderr)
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
        "profile": args.profile,
        "rate_hz": args.rate,
        "dense_points": args.dense,
        "grids_hz": {k: list(v) for k, v in
                     grids_for(args.rate, args.profile, args.continuous).items()},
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
                jobs = [(zd, args.rate, args.continuous, args.profile, args.seed, i,
                         args.maxiter, args.ftol, args.dense) for i in range(args.starts)]
                results = pool.map(run_start, jobs, chunksize=1)
                best = best_of(results)
                times.append(time.perf_counter() - t0)
            case = {
                "zd": zd,
                "times_s": times,
                "time_median_s": float(np.median(times)),
                "gamma_1_paper": paper_gamma_1(zd),
                "requirements": {k: v for k, v in requirements(args.profile, zd)._asdict().items()
                                 if k not in ("vertices", "family")},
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
                    "cross_check": cross_check(zd, theta, args.rate, args.profile),
                    "per_eval_s": per_eval_cost(
                        Problem(zd, args.rate, args.continuous,
                                grids_for(args.rate, args.profile, args.continuous),
                                args.profile), theta),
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

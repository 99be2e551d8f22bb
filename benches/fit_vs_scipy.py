#!/usr/bin/env python3
"""Time to converge: spherefit's fit vs scipy.optimize.least_squares on the same objective.

Makes or completes the shared venv benches/.venv (numpy + scipy, installed if missing), runs the Rust bench binary
(`cargo bench --bench fit_vs_scipy -- --dump FILE`), which generates a synthetic
~20k points x 40 point lights problem, fits it and prints its time and objective (1); then
loads the same problem and fits objective (1) jointly over (BRDFs, weights) with
scipy's least_squares (method 'trf', sparse finite-difference Jacobian via jac_sparsity,
lsmr trust-region solver, same bounds). Prints both times, objectives and the ratio.

Start point for scipy: truth perturbed (every parameter x 1.1), which favours scipy;
spherefit starts from its own initialisation (k-means etc.), as in production, and fits
with FitConfig::polish (variable projection on objective (1) after the penalised
alternation); the Rust bench also prints the default configuration's figures.
Run: python3 benches/fit_vs_scipy.py   (from the repository root)
"""
import os
import re
import subprocess
import sys
import time

import benchvenv  # noqa: E402  (benches/, beside this script)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

benchvenv.ensure('numpy, scipy', ['numpy', 'scipy'])

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402
from scipy.sparse import lil_matrix  # noqa: E402

LIT_COS_MIN = 0.05
DUMP = os.path.join(ROOT, "target", "fit_vs_scipy_problem.bin")

out = subprocess.run(
    ["cargo", "bench", "--bench", "fit_vs_scipy", "--", "--dump", DUMP],
    cwd=ROOT, check=True, capture_output=True, text=True,
).stdout
print(out.strip())
m = re.search(r"rust_seconds=([0-9.]+) objective=([0-9.e+-]+)", out)
rust_s, rust_q = float(m.group(1)), float(m.group(2))

raw = open(DUMP, "rb").read()
P, L = np.frombuffer(raw[:16], dtype="<u8")
P, L = int(P), int(L)
off = 16
pts = np.frombuffer(raw, "<f8", P * 9, off).reshape(P, 9); off += P * 9 * 8
lts = np.frombuffer(raw, "<f8", L * 6, off).reshape(L, 6); off += L * 6 * 8
obs = np.frombuffer(raw, "<f4", L * P * 3, off).reshape(L, P, 3).astype(np.float64); off += L * P * 3 * 4
truth = np.frombuffer(raw, "<f8", 14, off).reshape(2, 7); off += 14 * 8
tw = np.frombuffer(raw, "<f8", P * 2, off).reshape(P, 2)

n, v, pos = pts[:, 0:3], pts[:, 3:6], pts[:, 6:9]
# Geometry per (light, point), as spherefit::fit::LightSource::at.
d = lts[:, None, 0:3] - pos[None, :, :]
r2 = (d * d).sum(-1)
l = d / np.sqrt(r2)[..., None]
irr = lts[:, None, 3:6] / r2[..., None]
cos_i = (l * n[None]).sum(-1)
cos_r = (v * n).sum(-1)[None].repeat(L, 0)
h = l + v[None]
h /= np.linalg.norm(h, axis=-1, keepdims=True)
cos_d = np.clip((h * n[None]).sum(-1), 1e-12, 1.0)
tan2 = np.maximum((1 - cos_d ** 2) / cos_d ** 2, 0.0)
use = (cos_i > LIT_COS_MIN) & (cos_r > 0)
li, pi = np.nonzero(use)
ci, cr, t2 = cos_i[use], cos_r[use], tan2[use]
E = irr[use]
I = obs[use]
S = len(li)


def model(x):
    a = x[:14].reshape(2, 7)
    g = x[14:].reshape(P, 2)
    pred = np.zeros((S, 3))
    for m in range(2):
        b = a[m, 6]
        lobe = np.exp(-t2 / b ** 2) / (4 * np.pi * b ** 2 * np.sqrt(ci * cr))
        f = a[m, None, 0:3] / np.pi + a[m, None, 3:6] * lobe[:, None]
        pred += g[pi, m, None] * f * (E * ci[:, None])
    return pred


def resid(x):
    return (model(x) - I).ravel()


nx = 14 + 2 * P
sp = lil_matrix((S * 3, nx), dtype=np.int8)
rows = np.arange(S * 3)
sp[:, :14] = 1
for m in range(2):
    sp[rows, 14 + 2 * np.repeat(pi, 3) + m] = 1
lo = np.zeros(nx)
hi = np.full(nx, np.inf)
for m in range(2):
    lo[m * 7 + 6], hi[m * 7 + 6] = 0.01, 1.0
x0 = np.concatenate([truth.ravel(), tw.ravel()]) * 1.1
x0 = np.clip(x0, lo, hi)
t0 = time.perf_counter()
res = least_squares(resid, x0, jac_sparsity=sp.tocsr(), bounds=(lo, hi), method="trf",
                    tr_solver="lsmr", x_scale="jac", ftol=1e-8, xtol=1e-8)
scipy_s = time.perf_counter() - t0
scipy_q = float((res.fun ** 2).sum())
print(f"scipy least_squares: seconds={scipy_s:.3f} objective={scipy_q:.6e} nfev={res.nfev} "
      f"status={res.status}")
print(f"spherefit: seconds={rust_s:.3f} objective={rust_q:.6e}")
print(f"time ratio scipy/spherefit = {scipy_s / rust_s:.2f}; objective ratio "
      f"spherefit/scipy = {rust_q / scipy_q:.4f}")

#!/usr/bin/env python3
"""The isotropic Ward fitted to the four Cornell gonioreflectometer measurements
(../shared/data/brdf-cornell, ASTM E1392) with scipy's least_squares: the reference that
tests/brdf.rs (`cornell_ward_fits_match_scipy`) holds the core's LM fit of the same
objective to (same parameters within 1%).

Spectral -> RGB: each row's 31 spectral BRDF values (400..700 nm, 10 nm) become linear
sRGB as the reflected colour under CIE D65, seen by the CIE 1931 2-degree observer:
XYZ = sum_l f(l) cmf(l) D65(l) / sum_l ybar(l) D65(l), RGB = M_sRGB XYZ (IEC 61966-2-1,
D65 white), with each channel's weights then divided by their sum so that a spectrally
flat BRDF b maps to RGB (b, b, b) exactly (the truncated 400..700 nm, 10 nm sum of D65
lands 0.3% off the sRGB white otherwise). The CMFs, D65 and M come from colour-science;
the 31 x 3 weights are written to tests/data/reference/cornell_rgb.csv, which the Rust
test reads, so both sides convert with the same numbers.

Objective (both sides): parameters x = (rho_d RGB, rho_s RGB, beta); one residual per
(row, channel), cos(theta_i) * (f_Ward(x) - f_measured): the radiance reflected under
unit irradiance, what a camera sees, so grazing rows (where Ward's 1/sqrt(cos cos) grows)
do not dominate. Geometry: n = +z, l = (sin ti cos pi, sin ti sin pi, cos ti), v likewise
from (theta_s, phi_s) (the mirror direction is phi_s = phi_i + pi).
Bounds rho >= 0, beta in [0.005, 1]. Start: for each beta of a grid, per channel the
non-negative least-squares (rho_d, rho_s); the best grid point (same in Rust).

Writes tests/data/reference/cornell_scipy.json and prints a Markdown table for
docs/brdf-cornell.md. Run from the repository root: python3 benches/brdf_cornell.py
(makes benches/.venv with numpy, scipy, colour-science on first use).
"""
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.path.join(ROOT, "benches", ".venv")
PY = os.path.join(VENV, "bin", "python")

if os.path.realpath(sys.prefix) != os.path.realpath(VENV):
    if not os.path.exists(PY):
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
    if subprocess.call([PY, "-c", "import numpy, scipy, colour"], stderr=subprocess.DEVNULL):
        subprocess.check_call([PY, "-m", "pip", "install", "-q", "numpy", "scipy",
                               "colour-science"])
    os.execv(PY, [PY] + sys.argv)

import warnings  # noqa: E402

warnings.filterwarnings("ignore")  # colour-science warns that matplotlib is absent
import colour  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

DATA = os.path.join(ROOT, "..", "shared", "data", "brdf-cornell")
REF = os.path.join(ROOT, "tests", "data", "reference")
MATERIALS = ["acryl_blue", "cayman", "garnet_red", "krylon_blue"]
BETA_MIN, BETA_MAX = 0.005, 1.0
# The start's beta grid: 0.005 * 2^(k/4), k = 0..30 (0.005 .. 0.9).
BETA_GRID = [BETA_MIN * 2 ** (k / 4) for k in range(31)]


def rgb_weights():
    wl = np.arange(400, 701, 10)
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    xyz = np.array([cmfs[w] for w in wl])  # 31 x 3
    d65 = np.array([colour.SDS_ILLUMINANTS["D65"][w] for w in wl])
    m = np.array(colour.models.RGB_COLOURSPACE_sRGB.matrix_XYZ_to_RGB)
    w = (xyz * d65[:, None]) / (xyz[:, 1] * d65).sum()  # per nm: XYZ per unit BRDF
    w = w @ m.T  # 31 x 3: RGB per unit BRDF at each wavelength
    flat = w.sum(axis=0)
    return wl, w / flat[None, :], flat


def read_astm(path):
    rows, wl = [], None
    with open(path) as f:
        for lineno, line in enumerate(f, 1):
            t = line.strip()
            if t.startswith("VARS"):
                names = t.split(None, 1)[1].split(",")
                assert names[:4] == ["theta_i", "phi_i", "theta_s", "phi_s"], f"{path}:{lineno}"
                wl = [int(n.removesuffix("nm")) for n in names[4:]]
            elif t and (t[0].isdigit() or t[0] == "-"):
                v = [float(x) for x in t.split(",")]
                assert len(v) == 35, f"{path}:{lineno}: {len(v)} fields"
                rows.append(v)
    a = np.array(rows)
    assert wl == list(range(400, 701, 10)), f"{path}: wavelengths {wl}"
    return a[:, :4], a[:, 4:]


def geometry(ang):
    ti, pi_, ts, ps = ang.T
    l = np.stack([np.sin(ti) * np.cos(pi_), np.sin(ti) * np.sin(pi_), np.cos(ti)], 1)
    v = np.stack([np.sin(ts) * np.cos(ps), np.sin(ts) * np.sin(ps), np.cos(ts)], 1)
    ci, cr = l[:, 2], v[:, 2]
    h = l + v
    hn = np.linalg.norm(h, axis=1)
    cd = np.clip(h[:, 2] / hn, 1e-12, 1.0)
    tan2 = np.maximum((1 - cd**2) / cd**2, 0.0)
    return ci, cr, tan2


def lobe(beta, ci, cr, tan2):
    return np.exp(-tan2 / beta**2) / (4 * np.pi * beta**2 * np.sqrt(ci * cr))


def nnls2(a, b, y):
    """min |p a + q b - y|^2 over p, q >= 0 (enumerating the supports)."""
    best = (0.0, 0.0, float(y @ y))
    cands = []
    g = np.array([[a @ a, a @ b], [a @ b, b @ b]])
    h = np.array([a @ y, b @ y])
    det = g[0, 0] * g[1, 1] - g[0, 1] ** 2
    if det > 0:
        p, q = np.linalg.solve(g, h)
        if p >= 0 and q >= 0:
            cands.append((p, q))
    if g[0, 0] > 0:
        cands.append((max(h[0] / g[0, 0], 0.0), 0.0))
    if g[1, 1] > 0:
        cands.append((0.0, max(h[1] / g[1, 1], 0.0)))
    for p, q in cands:
        r = p * a + q * b - y
        c = float(r @ r)
        if c < best[2]:
            best = (p, q, c)
    return best


def fit(ang, rgb):
    ci, cr, tan2 = geometry(ang)
    use = (ci > 0) & (cr > 0)
    ci, cr, tan2, y = ci[use], cr[use], tan2[use], rgb[use] * ci[use, None]
    a = ci / np.pi

    def start():
        best = None
        for beta in BETA_GRID:
            b = ci * lobe(beta, ci, cr, tan2)
            sol = [nnls2(a, b, y[:, c]) for c in range(3)]
            cost = sum(s[2] for s in sol)
            if best is None or cost < best[0]:
                best = (cost, [s[0] for s in sol] + [s[1] for s in sol] + [beta])
        return np.array(best[1])

    def resid(x):
        s = lobe(x[6], ci, cr, tan2)
        pred = ci[:, None] * (x[None, 0:3] / np.pi + x[None, 3:6] * s[:, None])
        return (pred - y).ravel()

    def jac(x):
        b = x[6]
        s = lobe(b, ci, cr, tan2)
        ds = s * (2 * tan2 / b**3 - 2 / b)
        J = np.zeros((len(ci), 3, 7))
        for c in range(3):
            J[:, c, c] = ci / np.pi
            J[:, c, 3 + c] = ci * s
            J[:, c, 6] = ci * x[3 + c] * ds
        return J.reshape(-1, 7)

    x0 = start()
    lo = np.array([0.0] * 6 + [BETA_MIN])
    hi = np.array([np.inf] * 6 + [BETA_MAX])
    x0 = np.clip(x0, lo, hi)
    res = least_squares(resid, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                        ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=10000)
    r = res.fun
    return {
        "start": x0.tolist(),
        "rho_d": res.x[0:3].tolist(),
        "rho_s": res.x[3:6].tolist(),
        "beta": float(res.x[6]),
        "cost": float(r @ r),
        "rows": int(use.sum()),
        "rms": float(np.sqrt(r @ r / r.size)),
        "relative_rms": float(np.sqrt((r @ r) / (y.ravel() @ y.ravel()))),
        "scipy_status": int(res.status),
        "nfev": int(res.nfev),
    }


def main():
    wl, w, flat = rgb_weights()
    with open(os.path.join(REF, "cornell_rgb.csv"), "w") as f:
        f.write("# benches/brdf_cornell.py: linear sRGB per unit spectral BRDF at each wavelength "
                "(CIE 1931 2-degree CMFs x D65, XYZ -> sRGB; each column sums to 1)\n")
        f.write("nm,r,g,b\n")
        for k in range(len(wl)):
            f.write(f"{wl[k]},{w[k, 0]!r},{w[k, 1]!r},{w[k, 2]!r}\n")
    out = {
        "source": "benches/brdf_cornell.py",
        "versions": {"numpy": np.__version__, "scipy": scipy.__version__,
                     "colour-science": colour.__version__},
        "white_before_normalisation": flat.tolist(),
        "materials": {},
    }
    print("| material | rows | ρd (R, G, B) | ρs (R, G, B) | β | RMS residual (1/sr·cos) | relative RMS |")
    print("|---|---|---|---|---|---|---|")
    for name in MATERIALS:
        ang, spec = read_astm(os.path.join(DATA, f"{name}.astm"))
        r = fit(ang, spec @ w)
        out["materials"][name] = r
        f3 = lambda v: ", ".join(f"{x:.4f}" for x in v)  # noqa: E731
        print(f"| {name} | {r['rows']} | {f3(r['rho_d'])} | {f3(r['rho_s'])} | {r['beta']:.4f} "
              f"| {r['rms']:.4g} | {r['relative_rms']:.3f} |")
    with open(os.path.join(REF, "cornell_scipy.json"), "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()

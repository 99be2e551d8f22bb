#!/usr/bin/env python3
"""The DiLiGenT ball's held-out reference, on the pixels tests/fit.rs uses
(`diligent_ball_holdout_odd_true_normals`), with scipy's least_squares: Ward K=1 and
Lambert K=1 fitted on the 1st, 3rd, ... lights, scored on the 2nd, 4th, ... by the relative
RMSE sqrt(sum (pred - obs)^2 / sum obs^2). Writes tests/data/reference/diligent_holdout.json,
which the Rust test holds the core's fit to.

Pixels: every 8th pixel of mask.png in row-major order (the 8th, 16th, ...), whose true
normal (Normal_gt_f32le_512x612x3.raw) is finite with length > 0.5, normalised; view
(0, 0, 1). Observations: code / 65535 / the light's row of light_intensities.txt, rounded
to float32 as the Rust loader does; a pixel with any channel at 65535 is invalid in that
image. Lights: distant, direction from light_directions.txt (normalised), irradiance 1.
A sample enters the fit (and the score) if valid, n.l > 0.05 and n.v > 0.

Objective (1) with K = 1: per pixel a weight gamma >= 0 times one BRDF. The weights are
eliminated (variable projection: gamma_p = max(0, <a_p, o_p> / <a_p, a_p>) over the pixel's
kept samples, a_p the BRDF's radiance there), so scipy fits the BRDF alone; rho_d R is held
at 1 (gamma and the rho's trade one common scale, which the held-out score does not see).
Ward: rho_d G, B, rho_s RGB, beta in [0.01, 1] (the core's FitConfig bounds); Lambert:
rho_d G, B. Started from a beta grid (Ward) as the core's initialisation does, 'trf' with
a 3-point finite-difference Jacobian, ftol = xtol = gtol = 1e-12.

Run from the repository root: python3 benches/diligent_holdout.py (makes benches/.venv with
numpy, scipy, opencv-python-headless on first use).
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
    if subprocess.call([PY, "-c", "import numpy, scipy, cv2"], stderr=subprocess.DEVNULL):
        subprocess.check_call([PY, "-m", "pip", "install", "-q", "numpy", "scipy",
                               "opencv-python-headless"])
    os.execv(PY, [PY] + sys.argv)

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

DIR = os.path.join(ROOT, "..", "shared", "data", "diligent-ball")
OUT = os.path.join(ROOT, "tests", "data", "reference", "diligent_holdout.json")
STRIDE = 8
LIT_COS_MIN = 0.05
BETA_MIN, BETA_MAX = 0.01, 1.0


def rgb16(path):
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    assert img is not None and img.dtype == np.uint16, path
    return img[..., ::-1].reshape(-1, 3)


def load():
    names = [l.strip() for l in open(os.path.join(DIR, "filenames.txt")) if l.strip()]
    dirs = np.loadtxt(os.path.join(DIR, "light_directions.txt"))
    ints = np.loadtxt(os.path.join(DIR, "light_intensities.txt"))
    mask_img = cv2.imread(os.path.join(DIR, "mask.png"), cv2.IMREAD_UNCHANGED)
    mask = (mask_img.reshape(mask_img.shape[0] * mask_img.shape[1], -1) > 0).any(axis=1)
    h, w = mask_img.shape[:2]
    normals = np.fromfile(os.path.join(DIR, "Normal_gt_f32le_512x612x3.raw"), "<f4")
    normals = normals.reshape(h * w, 3).astype(np.float64)
    idx = np.nonzero(mask)[0]
    idx = idx[STRIDE - 1 :: STRIDE]  # the 8th, 16th, ... mask pixel
    n = normals[idx]
    nn = np.linalg.norm(n, axis=1)
    ok = np.isfinite(nn) & (nn > 0.5)
    idx, n = idx[ok], n[ok] / nn[ok, None]
    obs, valid = [], []
    for j, name in enumerate(names):
        px = rgb16(os.path.join(DIR, name))[idx]
        valid.append((px < 65535).all(axis=1))
        obs.append((px.astype(np.float64) / 65535.0 / ints[j]).astype(np.float32).astype(np.float64))
    d = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    return idx, n, d, np.array(obs), np.array(valid)


def geometry(n, d):
    """Per (light, pixel): cos_i, cos_r, tan^2 delta, as spherefit::ward::Geometry."""
    v = np.array([0.0, 0.0, 1.0])
    ci = d @ n.T  # L x P
    cr = np.broadcast_to(n @ v, ci.shape)
    h = d[:, None, :] + v[None, None, :]
    hn = np.linalg.norm(h, axis=2)
    cd = np.clip((h * n[None]).sum(axis=2) / hn, 1e-12, 1.0)
    tan2 = np.maximum((1 - cd**2) / cd**2, 0.0)
    return ci, cr, tan2


def radiance(x, model, ci, cr, tan2):
    """L x P x 3 radiance of the BRDF x under unit irradiance (0 where not usable)."""
    rho_d = np.array([1.0, x[0], x[1]])
    f = np.broadcast_to(rho_d / np.pi, ci.shape + (3,)).copy()
    if model == "ward":
        b = x[5]
        lobe = np.exp(-tan2 / b**2) / (4 * np.pi * b**2 * np.sqrt(np.maximum(ci * cr, 1e-300)))
        f += np.asarray(x[2:5])[None, None, :] * lobe[..., None]
    return f * ci[..., None]


def gammas(a, o, use):
    aa = (a * a * use[..., None]).sum(axis=(0, 2))
    ao = (a * o * use[..., None]).sum(axis=(0, 2))
    return np.where(aa > 0, np.maximum(ao / np.where(aa > 0, aa, 1), 0), 0)


def fit(model, kept, held, geo):
    ci, cr, tan2 = geo
    (ok, ov), (hk, hv) = kept, held
    use_k = ov & (ci[ok] > LIT_COS_MIN) & (cr[ok] > 0)
    use_h = hv & (ci[hk] > LIT_COS_MIN) & (cr[hk] > 0)
    o_k = OBS[ok]

    def resid(x):
        a = radiance(x, model, ci[ok], cr[ok], tan2[ok])
        g = gammas(a, o_k, use_k)
        r = (g[None, :, None] * a - o_k) * use_k[..., None]
        return r[use_k].ravel()

    if model == "ward":
        # Start: rho_d G, B from the median diffuse ratio, a beta grid with rho_s linear.
        best = None
        for beta in BETA_MIN * 2 ** (np.arange(0, 27) / 4):
            for rs in (0.01, 0.03, 0.1, 0.3, 1.0):
                x = np.array([1.0, 1.0, rs, rs, rs, min(beta, BETA_MAX)])
                c = float((resid(x) ** 2).sum())
                if best is None or c < best[0]:
                    best = (c, x)
        x0 = best[1]
        lo = [0.0, 0.0, 0.0, 0.0, 0.0, BETA_MIN]
        hi = [np.inf] * 5 + [BETA_MAX]
    else:
        x0 = np.array([1.0, 1.0])
        lo, hi = [0.0, 0.0], [np.inf, np.inf]
    res = least_squares(resid, x0, bounds=(lo, hi), method="trf", jac="3-point",
                        x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=2000)
    x = res.x
    a_k = radiance(x, model, ci[ok], cr[ok], tan2[ok])
    g = gammas(a_k, o_k, use_k)
    a_h = radiance(x, model, ci[hk], cr[hk], tan2[hk])
    pred = g[None, :, None] * a_h
    o_h = OBS[hk]
    m = use_h[..., None]
    rr = float(np.sqrt((((pred - o_h) ** 2) * m).sum() / ((o_h**2) * m).sum()))
    q = float((res.fun**2).sum())
    return {"holdout_relative_rmse": rr, "objective": q, "params": x.tolist(),
            "kept_samples": int(use_k.sum() * 3), "held_samples": int(use_h.sum() * 3),
            "scipy_status": int(res.status), "nfev": int(res.nfev)}


def main():
    global OBS
    idx, n, d, OBS, valid = load()
    geo = geometry(n, d)
    L = len(d)
    kept = (np.arange(0, L, 2), valid[0::2])
    held = (np.arange(1, L, 2), valid[1::2])
    out = {"source": "benches/diligent_holdout.py",
           "versions": {"numpy": np.__version__, "scipy": scipy.__version__},
           "pixels": int(len(idx)), "first_pixels": idx[:5].tolist(), "models": {}}
    for model in ("ward", "lambert"):
        r = fit(model, kept, held, geo)
        out["models"][model] = r
        print(f"{model} K=1: held-out relative RMSE {r['holdout_relative_rmse']:.5f}, "
              f"objective {r['objective']:.6e} on {r['kept_samples']} kept samples, "
              f"params {np.round(r['params'], 5).tolist()}")
    print(f"{len(idx)} pixels (every {STRIDE}th mask pixel with a true normal)")
    with open(OUT, "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()

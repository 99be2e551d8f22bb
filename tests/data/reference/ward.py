#!/usr/bin/env python3
"""Reference values of the isotropic Ward BRDF (the paper's eq. 2, Ward 1992's
normalisation), computed with NumPy from angles, for tests/synth.rs
(`ward_matches_numpy_reference_values`):

    f = rho_d / pi + rho_s * exp(-tan^2(delta) / alpha^2) / (4 pi alpha^2 sqrt(cos_i cos_r))

Independent of both Rust evaluations (the core's cos(delta) = n.h/|h| and the synth
renderer's split of h = l + v along and across n): here delta = arctan2(|h x n|, h.n)
and tan^2 is numpy's tan of it, squared; the cosines are dot products of the unit vectors
built from spherical angles.

Run: benches/.venv/bin/python tests/data/reference/ward.py > tests/data/reference/ward.csv
(any Python 3 with NumPy). Columns: n, l, v (unit vectors, 3 each), alpha, rho_d (3),
rho_s (3), f (3, 1/sr); every float printed with repr (round-trips exactly).
"""
import numpy as np


def unit_from_angles(theta_deg, phi_deg):
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)])


def rotate(vec, axis, angle_deg):
    """Rodrigues rotation, so the normal is not always +z."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.radians(angle_deg)
    return vec * np.cos(t) + np.cross(a, vec) * np.sin(t) + a * np.dot(a, vec) * (1 - np.cos(t))


def ward(n, l, v, alpha, rho_d, rho_s):
    cos_i, cos_r = np.dot(n, l), np.dot(n, v)
    h = l + v
    delta = np.arctan2(np.linalg.norm(np.cross(h, n)), np.dot(h, n))
    lobe = np.exp(-np.tan(delta) ** 2 / alpha**2) / (
        4 * np.pi * alpha**2 * np.sqrt(cos_i * cos_r)
    )
    return np.asarray(rho_d) / np.pi + np.asarray(rho_s) * lobe


# (theta_l, phi_l, theta_v, phi_v) about a normal +z, then the frame rotated by
# (axis, angle); alpha; rho_d; rho_s.
CASES = [
    # Normal incidence, mirror: the lobe's peak 1/(4 pi alpha^2).
    ((0, 0, 0, 0), ([1, 0, 0], 0), 0.1, [0.5, 0.3, 0.2], [0.2, 0.25, 0.3]),
    # Oblique mirror (theta_i = theta_r = 60 deg): the peak over sqrt(cos_i cos_r) = 0.5.
    ((60, 0, 60, 180), ([0, 1, 0], 0), 0.1, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]),
    # Off the mirror direction, in the plane of incidence.
    ((45, 0, 30, 180), ([0, 0, 1], 0), 0.2, [0.1, 0.2, 0.3], [0.05, 0.05, 0.05]),
    # Out of the plane, a sharp lobe.
    ((35, 20, 40, 210), ([1, 1, 0], 30), 0.05, [0.78, 0.76, 0.72], [0.04, 0.04, 0.04]),
    # Rough, far off the peak.
    ((70, 0, 10, 90), ([0.3, -0.5, 0.8], 50), 0.35, [0.14, 0.20, 0.16], [0.3, 0.2, 0.1]),
    # Grazing light, tilted normal.
    ((85, 45, 20, 200), ([0, 1, 1], -70), 0.15, [0.18, 0.18, 0.18], [0.5, 0.4, 0.3]),
    # Near the peak of a very sharp lobe (delta about 1.3 alpha).
    ((30, 0, 31.5, 180), ([1, 0, 0], 15), 0.02, [0.05, 0.3, 0.05], [0.3, 0.3, 0.3]),
    # Grazing view.
    ((20, 120, 80, 300), ([0.2, 0.9, -0.1], 110), 0.25, [0.6, 0.1, 0.4], [0.08, 0.02, 0.05]),
]


def main():
    cols = ["n", "l", "v"]
    head = [f"{c}{i}" for c in cols for i in "xyz"] + ["alpha"]
    head += [f"{c}{i}" for c in ["rho_d", "rho_s", "f"] for i in "rgb"]
    print(",".join(head))
    for (tl, pl, tv, pv), (axis, ang), alpha, rho_d, rho_s in CASES:
        z = np.array([0.0, 0.0, 1.0])
        n = rotate(z, axis, ang)
        l = rotate(unit_from_angles(tl, pl), axis, ang)
        v = rotate(unit_from_angles(tv, pv), axis, ang)
        f = ward(n, l, v, alpha, rho_d, rho_s)
        row = list(n) + list(l) + list(v) + [alpha] + list(rho_d) + list(rho_s) + list(f)
        print(",".join(repr(float(x)) for x in row))


if __name__ == "__main__":
    main()

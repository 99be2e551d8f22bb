"""Evaluates the exported Ward plugin (`ward.py`) at given directions (tests/export.rs).

usage: ward_eval.py DIR_WITH_WARD_PY < CASES.json

CASES.json: {"material": {"rho_d": [r,g,b], "rho_s": [r,g,b], "beta": b},
             "pairs": [[wi_xyz, wo_xyz], ...]} in the surface's local frame (n = +z; wi
toward the viewer, wo toward the light, as Mitsuba's eval takes them). Prints a JSON list
of the plugin's eval (f · cos θ_light, RGB) per pair, through Mitsuba's own BSDF interface
(variant scalar_rgb).
"""
import json
import sys

import mitsuba as mi


def main() -> int:
    mi.set_variant("scalar_rgb")
    sys.path.insert(0, sys.argv[1])
    import ward  # noqa: F401  (registers spherefit_ward)

    cases = json.load(sys.stdin)
    m = cases["material"]
    bsdf = mi.load_dict({
        "type": "spherefit_ward",
        "rho_d_0": {"type": "rgb", "value": m["rho_d"]},
        "rho_s_0": {"type": "rgb", "value": m["rho_s"]},
        "beta_0": m["beta"],
    })
    ctx = mi.BSDFContext()
    out = []
    for wi, wo in cases["pairs"]:
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*wi)
        v = bsdf.eval(ctx, si, mi.Vector3f(*wo))
        out.append([float(v[0]), float(v[1]), float(v[2])])
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Compare `spherefit hdr` with OpenCV (CalibrateDebevec + MergeDebevec) in one run.

Run through benches/opencv_compare.sh, which builds the release binary; this script makes
or completes the shared venv benches/.venv itself (benchvenv.ensure: opencv-python-headless,
numpy, openexr), so `python3 benches/opencv_compare.py bench` works too once the binary is
built.

  memorial : both tools on ../shared/data/hdr-memorial (16 exposures); prints each one's
             log-luminance correlation with Debevec's own memorial.hdr over valid pixels
             (blue border excluded) and the median absolute log deviation.
  bench    : renders a 1920x1080 x 5 bracket (known radiance through a toe+shoulder curve,
             8-bit PNG), then times, best of N runs each:
               - `spherefit hdr` end to end (decode, calibrate, merge, write EXR + curve);
               - OpenCV end to end (imread x5, CalibrateDebevec, MergeDebevec, imwrite .hdr:
                 this wheel has no EXR writer);
               - OpenCV CalibrateDebevec + MergeDebevec alone, frames already in memory.
             With SPHEREFIT_BASELINE_BIN=/path/to/an/older/spherefit, that binary is timed
             too, in the same run, and its output EXR compared byte for byte with this one's.
"""
import os
import subprocess
import sys
import tempfile
import time

import benchvenv  # noqa: E402  (benches/, beside this script)

# openexr reads spherefit's EXR (OpenCV's reader rejects the extra `valid` channel).
benchvenv.ensure('cv2, numpy, OpenEXR', ['opencv-python-headless', 'numpy', 'openexr'])

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# SPHEREFIT_BIN: another build of the binary (default: this tree's release build).
BIN = os.environ.get("SPHEREFIT_BIN", os.path.join(ROOT, "target", "release", "spherefit"))
DATA = os.path.join(ROOT, "..", "shared", "data")


def log_lum(rgb):
    # rgb: H x W x 3 in R, G, B order.
    y = 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]
    return np.log(np.maximum(y, 1e-30))


def compare(name, rgb, valid, ref):
    m = valid & (ref.min(axis=2) > 0) & (rgb.min(axis=2) > 0)
    a, b = log_lum(rgb)[m], log_lum(ref)[m]
    r = np.corrcoef(a, b)[0, 1]
    d = a - b
    mad = np.median(np.abs(d - np.median(d)))
    print(f"{name:<28} corr(log lum) = {r:.4f}   median |dlog| = {mad:.3f}   pixels = {m.sum()}")
    return r


def memorial():
    d = os.path.join(DATA, "hdr-memorial")
    times = {}
    for line in open(os.path.join(d, "exposure_times_seconds.txt")):
        f = line.split()
        if len(f) == 2:
            times[f[0]] = float(f[1])
    names = sorted(times)
    ref = cv2.imread(os.path.join(d, "memorial.hdr"), cv2.IMREAD_UNCHANGED)[..., ::-1]
    imgs = [cv2.imread(os.path.join(d, n)) for n in names]
    border = np.all(imgs[0][..., ::-1] == (0, 0, 255), axis=2)
    for im in imgs[1:]:
        border |= np.all(im[..., ::-1] == (0, 0, 255), axis=2)
    t = np.array([times[n] for n in names], dtype=np.float32)

    resp = cv2.createCalibrateDebevec().process(imgs, t)
    hdr = cv2.createMergeDebevec().process(imgs, t, resp)[..., ::-1]
    compare("OpenCV defaults", hdr, ~border, ref)

    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "m.exr")
        cmd = [BIN, "hdr", "--times", os.path.join(d, "exposure_times_seconds.txt"),
               "--out", out, "--invalid-color", "0,0,255"] + [os.path.join(d, n) for n in names]
        cmd += sys.argv[2:]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        rgb, valid = read_spherefit_exr(out)
    compare("spherefit hdr " + " ".join(sys.argv[2:]), rgb, valid, ref)


def read_spherefit_exr(path):
    # OpenCV's EXR reader rejects the extra `valid` channel, so read with OpenEXR.
    import OpenEXR

    with OpenEXR.File(path) as f:
        ch = f.channels()
        return ch["RGB"].pixels.astype(np.float64), ch["valid"].pixels > 0.5


def render_bracket(d, w=1920, h=1080, times=(1 / 250, 1 / 60, 1 / 15, 1 / 4, 1.0)):
    """A log-radiance ramp with texture, through a toe+shoulder curve, with noise."""
    rng = np.random.default_rng(1)
    x = np.linspace(0, 1, w)[None, :]
    y = np.linspace(0, 1, h)[:, None]
    logE = -4 + 9 * x + 0.5 * np.sin(40 * x) * np.cos(25 * y)
    E = np.exp(logE)[..., None] * np.array([1.0, 0.8, 0.6])
    p, c = 1.4, 1.0
    names = []
    with open(os.path.join(d, "times.txt"), "w") as f:
        for k, t in enumerate(times):
            X = E * t * (1 + 0.01 * rng.standard_normal(E.shape))
            Z = 260 * np.maximum(X, 0) ** p / (np.maximum(X, 0) ** p + c ** p)
            Z = np.clip(np.round(Z + rng.standard_normal(Z.shape) * 0.5), 0, 255).astype(np.uint8)
            n = f"f{k}.png"
            cv2.imwrite(os.path.join(d, n), Z[..., ::-1])
            f.write(f"{n} {t}\n")
            names.append(n)
    return names, np.array(times, dtype=np.float32)


def best(fn, n):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def bench():
    runs = 5
    print(f"cv2 {cv2.__version__}, numpy {np.__version__}, threads {cv2.getNumThreads()}")
    with tempfile.TemporaryDirectory() as d:
        names, t = render_bracket(d)
        paths = [os.path.join(d, n) for n in names]
        out = os.path.join(d, "sf.exr")

        def run(binary, out):
            subprocess.run([binary, "hdr", "--times", os.path.join(d, "times.txt"), "--out", out]
                           + paths, check=True, stdout=subprocess.DEVNULL)

        def ours():
            run(BIN, out)

        base_bin = os.environ.get("SPHEREFIT_BASELINE_BIN")
        base_out = os.path.join(d, "base.exr")

        def baseline():
            run(base_bin, base_out)

        def cv_full():
            imgs = [cv2.imread(p) for p in paths]
            resp = cv2.createCalibrateDebevec().process(imgs, t)
            hdr = cv2.createMergeDebevec().process(imgs, t, resp)
            # This wheel has no EXR writer; Radiance .hdr is its float output.
            cv2.imwrite(os.path.join(d, "cv.hdr"), hdr)

        imgs = [cv2.imread(p) for p in paths]

        def cv_core():
            resp = cv2.createCalibrateDebevec().process(imgs, t)
            cv2.createMergeDebevec().process(imgs, t, resp)

        resp = cv2.createCalibrateDebevec().process(imgs, t)

        def cv_merge():
            cv2.createMergeDebevec().process(imgs, t, resp)

        # Round-robin, best of `runs` each: on a shared machine every tool meets the same
        # load, rather than one tool a quiet minute and the next a busy one.
        fns = [ours, cv_full, cv_core, cv_merge] + ([baseline] if base_bin else [])
        ts = [[] for _ in fns]
        for _ in range(runs):
            for f, t_ in zip(fns, ts):
                t_.append(best(f, 1))
        a, b, c, m = (min(t_) for t_ in ts[:4])
        z = min(ts[4]) if base_bin else None
        spread = max(ts[0]) / a
        print(f"1920x1080 x 5, 8-bit RGB, best of {runs} (round-robin):")
        print(f"  spherefit hdr (decode+calibrate+merge+write EXR+curve): {a * 1e3:8.1f} ms")
        print(f"  OpenCV (imread+Calibrate+Merge+imwrite HDR):             {b * 1e3:8.1f} ms")
        print(f"  OpenCV Calibrate+Merge, frames in memory:                {c * 1e3:8.1f} ms")
        print(f"  OpenCV MergeDebevec alone, frames in memory:             {m * 1e3:8.1f} ms")
        if z is not None:
            same = open(out, "rb").read() == open(base_out, "rb").read()
            print(f"  baseline spherefit hdr ({base_bin}):  {z * 1e3:8.1f} ms"
                  f"   (EXR bytes {'identical' if same else 'DIFFER'})")
            print(f"  end-to-end ratio OpenCV / baseline spherefit: {b / z:.2f}x")
        print(f"  end-to-end ratio OpenCV / spherefit: {b / a:.2f}x"
              f"   (spherefit's slowest run {spread:.2f}x its best)")


if __name__ == "__main__":
    mode = sys.argv[1] if len(sys.argv) > 1 else "bench"
    {"memorial": memorial, "bench": bench}[mode]()

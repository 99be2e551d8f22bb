"""The shared Python venv of the benches (benches/.venv), for the scripts beside this file.

Several scripts share one venv but need different packages (opencv_compare.py OpenCV and
OpenEXR, fit_vs_scipy.py scipy, brdf_cornell.py colour-science): each calls `ensure` with
what it imports, which makes the venv if it is missing, installs what it lacks (also when
another script made the venv, and also when the script was started with the venv's own
Python) and re-executes the calling script under the venv's Python.
"""
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VENV = os.path.join(ROOT, "benches", ".venv")
PY = os.path.join(VENV, "bin", "python")


def ensure(imports, packages):
    """Runs the calling script in benches/.venv with `imports` importable.

    `imports`: the modules as `import` names them ("numpy, scipy"); `packages`: the PyPI
    names that provide them. Returns only when already running in the venv.
    """
    inside = os.path.realpath(sys.prefix) == os.path.realpath(VENV)
    if not inside and not os.path.exists(PY):
        subprocess.check_call([sys.executable, "-m", "venv", VENV])
    # Checked also when already running in the venv (`benches/.venv/bin/python X.py`, as
    # opencv_compare.sh runs its script): another script may have made it without these.
    if subprocess.run([PY, "-c", f"import {imports}"], capture_output=True).returncode != 0:
        subprocess.check_call([PY, "-m", "pip", "install", "-q", *packages])
    if not inside:
        os.execv(PY, [PY] + sys.argv)

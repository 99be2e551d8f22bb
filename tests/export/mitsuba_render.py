"""Renders a Mitsuba 3 scene written by `spherefit export --format mitsuba` (tests/export.rs).

usage: mitsuba_render.py SCENE.xml OUT.exr SPP

Variant scalar_rgb. Imports the export's `ward.py` (beside the scene; it registers the
`spherefit_ward` BSDF that scene-ward.xml uses). Mitsuba's `direct` integrator picks one
light at random per sample, so with several point lights the image is rendered once per
light (the scene with only that emitter) and the images are summed: each render then has no
light-selection noise, only the pixel sampling's. Writes the linear RGB sum as an EXR and
prints one line.
"""
import os
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

import mitsuba as mi


def main() -> int:
    scene_path, out_path, spp = sys.argv[1], sys.argv[2], int(sys.argv[3])
    mi.set_variant("scalar_rgb")
    here = os.path.dirname(os.path.abspath(scene_path))
    sys.path.insert(0, here)
    import ward  # noqa: F401  (registers spherefit_ward)

    tree = ET.parse(scene_path)
    root = tree.getroot()
    emitters = root.findall("emitter")
    if not emitters:
        print(f"{scene_path}: no emitter")
        return 1
    total = None
    start = time.time()
    for keep in range(len(emitters)):
        for e in root.findall("emitter"):
            root.remove(e)
        root.append(emitters[keep])
        # Written beside the scene so its relative file names resolve.
        fd, one = tempfile.mkstemp(suffix=".xml", dir=here)
        os.close(fd)
        try:
            tree.write(one)
            scene = mi.load_file(one, spp=spp)
        finally:
            os.remove(one)
        image = mi.render(scene, spp=spp)
        total = image if total is None else total + image
    mi.Bitmap(total).write(out_path)
    print(
        f"mitsuba {mi.__version__} (scalar_rgb) rendered {os.path.basename(scene_path)}: "
        f"{len(emitters)} light(s) one at a time, {spp} spp, {time.time() - start:.1f} s -> {out_path}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Renders a Mitsuba 3 scene written by spherefit's export (tests/export.rs).

usage: mitsuba_render.py SCENE.xml OUT.exr SPP

Variant scalar_rgb (CPU, no JIT), one thread per core Mitsuba sees; writes the hdrfilm's
linear RGB as an EXR.
"""
import sys

import mitsuba as mi


def main() -> int:
    scene_path, out_path, spp = sys.argv[1], sys.argv[2], int(sys.argv[3])
    mi.set_variant("scalar_rgb")
    scene = mi.load_file(scene_path, spp=spp)
    image = mi.render(scene, spp=spp)
    mi.Bitmap(image).write(out_path)
    print(f"mitsuba {mi.__version__} rendered {scene_path} at {spp} spp -> {out_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Validates a .mtlx written by spherefit's export with MaterialX itself (tests/export.rs).

usage: mtlx_validate.py FILE.mtlx

Loads the standard data libraries, runs Document.validate(), checks that every node
resolves to a node definition, and generates GLSL for the material (MaterialX's own code
generator must accept the graph). Prints one summary line; exits 1 on any failure.
"""
import sys

import MaterialX as mx
import MaterialX.PyMaterialXGenGlsl as mx_gen_glsl
import MaterialX.PyMaterialXGenShader as mx_gen_shader


def main() -> int:
    path = sys.argv[1]
    doc = mx.createDocument()
    mx.readFromXmlFile(doc, path)
    names = {n.getName() for n in doc.getNodes()}
    libs = mx.createDocument()
    search = mx.getDefaultDataSearchPath()
    mx.loadLibraries(mx.getDefaultDataLibraryFolders(), search, libs)
    doc.importLibrary(libs)
    valid, message = doc.validate()
    if not valid:
        print(f"MaterialX {mx.getVersionString()}: {path} is invalid:\n{message}")
        return 1
    ours = [n for n in doc.getNodes() if n.getName() in names]
    unresolved = [n.getName() for n in ours if n.getNodeDef() is None]
    if unresolved:
        print(f"nodes without a node definition: {unresolved}")
        return 1
    materials = doc.getMaterialNodes()
    if len(materials) != 1:
        print(f"expected one material, found {len(materials)}")
        return 1
    generator = mx_gen_glsl.GlslShaderGenerator.create()
    context = mx_gen_shader.GenContext(generator)
    context.registerSourceCodeSearchPath(search)
    shader = generator.generate("spherefit", materials[0], context)
    if shader is None:
        print("the GLSL generator returned no shader")
        return 1
    pixel = shader.getSourceCode(mx_gen_shader.PIXEL_STAGE)
    shaders = [n for n in ours if n.getCategory() == "standard_surface"]
    print(
        f"MaterialX {mx.getVersionString()}: {path} valid; {len(ours)} nodes, "
        f"{len(shaders)} standard_surface, GLSL pixel shader {len(pixel)} chars"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

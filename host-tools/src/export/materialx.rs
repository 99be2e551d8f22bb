//! The MaterialX export: `material.mtlx`, the weight textures it reads (EXR, one f32
//! channel each) and `mesh.obj` (the geometry it was made for; MaterialX itself holds no
//! geometry, camera or lights).
//!
//! **Graph.** One `standard_surface` per material with the fitted inputs
//! (`convert::fit_standard_surface`; metalness, coat, sheen, subsurface, transmission, thin
//! film and diffuse_roughness 0), mixed per texel by `mix` nodes of type `surfaceshader`
//! over the weight textures, the same tree as the Mitsuba export (`mitsuba` module docs):
//! `B_m = mix(bg = SR_m, fg = B_{m+1}, mix = u_m)` and the result `mix(bg = black, fg = B_0,
//! mix = c)` with `c = Σγ/g`. Mixing shaders, rather than baking per-texel parameters as
//! for glTF, keeps the mixture exact: a surface-shader mix is linear in the radiance, a
//! parameter mix is not (roughness and IOR enter non-linearly). The global factor `g`
//! (the largest Σγ) is folded exactly into `base` (= g) and `specular_color` (× g): the
//! layer's response is linear in both and its albedo (which darkens the base) depends on
//! neither.
//!
//! **Textures**: `image` nodes of type float, `uaddressmode`/`vaddressmode` `periodic` for a
//! tiled texture and `clamp` otherwise, `filtertype` linear, on `texcoord` 0. MaterialX's texture space has its origin at the
//! bottom-left with the image's first row at v = 1, spherefit's convention, so the
//! textures are stored as they are and the OBJ's UVs are used unchanged.

use std::fmt::Write as _;
use std::path::Path;

use super::model::StandardSurface;
use super::{write_file, BlendPlanes, ExportError, ExportScene};

/// What [`write()`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct MaterialxFiles {
    /// File names, `material.mtlx` first.
    pub files: Vec<String>,
    /// The weight planes the document reads (with the global factor `g`).
    pub planes: BlendPlanes,
}

/// The weight planes of a MaterialX export of `scene`: the global factor from the texture
/// alone, `g = max Σγ` (standard_surface takes inputs above 1, so nothing is clipped).
pub fn planes(scene: &ExportScene<'_>) -> BlendPlanes {
    BlendPlanes::new(scene.texture, BlendPlanes::unclipped_gain(scene.texture))
}

/// Writes the MaterialX export of `scene` into `dir` (which must exist): `surfaces` are
/// the fitted standard surfaces, one per material.
pub fn write(
    dir: &Path,
    scene: &ExportScene<'_>,
    surfaces: &[StandardSurface],
) -> Result<MaterialxFiles, ExportError> {
    scene.check()?;
    let k = scene.texture.materials();
    if surfaces.len() != k {
        return Err(ExportError::Invalid(format!(
            "{} standard surfaces for {k} materials",
            surfaces.len()
        )));
    }
    let planes = planes(scene);
    let mut files = vec!["material.mtlx".to_string(), "mesh.obj".to_string()];
    files.extend(planes.write(dir)?);
    write_file(dir, "mesh.obj", scene.mesh.to_obj().as_bytes())?;
    let address = if planes.tile { "periodic" } else { "clamp" };
    write_file(
        dir,
        "material.mtlx",
        document(surfaces, planes.gain, k, address).as_bytes(),
    )?;
    Ok(MaterialxFiles { files, planes })
}

fn color(c: [f64; 3]) -> String {
    format!("{}, {}, {}", c[0], c[1], c[2])
}

fn image(name: &str, file: &str, address: &str) -> String {
    format!(
        "  <image name=\"{name}\" type=\"float\">\n    <input name=\"file\" type=\"filename\" value=\"{file}\" />\n    <input name=\"default\" type=\"float\" value=\"0\" />\n    <input name=\"uaddressmode\" type=\"string\" value=\"{address}\" />\n    <input name=\"vaddressmode\" type=\"string\" value=\"{address}\" />\n    <input name=\"filtertype\" type=\"string\" value=\"linear\" />\n  </image>\n"
    )
}

fn surface(name: &str, s: &StandardSurface, gain: f64) -> String {
    let mut out = format!("  <standard_surface name=\"{name}\" type=\"surfaceshader\">\n");
    let f = |out: &mut String, input: &str, v: f64| {
        let _ = writeln!(
            out,
            "    <input name=\"{input}\" type=\"float\" value=\"{v}\" />"
        );
    };
    let c = |out: &mut String, input: &str, v: [f64; 3]| {
        let _ = writeln!(
            out,
            "    <input name=\"{input}\" type=\"color3\" value=\"{}\" />",
            color(v)
        );
    };
    f(&mut out, "base", s.base * gain);
    c(&mut out, "base_color", s.base_color);
    f(&mut out, "diffuse_roughness", 0.0);
    f(&mut out, "metalness", 0.0);
    f(&mut out, "specular", s.specular);
    c(
        &mut out,
        "specular_color",
        s.specular_color.map(|x| x * gain),
    );
    f(&mut out, "specular_roughness", s.specular_roughness);
    f(&mut out, "specular_IOR", s.specular_ior);
    for zero in [
        "coat",
        "sheen",
        "subsurface",
        "transmission",
        "thin_film_thickness",
        "emission",
    ] {
        f(&mut out, zero, 0.0);
    }
    out.push_str("  </standard_surface>\n");
    out
}

fn document(surfaces: &[StandardSurface], gain: f64, k: usize, address: &str) -> String {
    let mut s = String::new();
    s.push_str("<?xml version=\"1.0\"?>\n");
    s.push_str("<!-- spherefit export (docs/export.md): K standard_surface shaders mixed per texel by the weight textures -->\n");
    s.push_str("<materialx version=\"1.39\" colorspace=\"lin_rec709\">\n");
    let _ = writeln!(
        s,
        "  <!-- global weight factor g = {gain}: base and specular_color carry it, coverage.exr holds sum(gamma)/g -->"
    );
    s.push_str(&image("coverage", "coverage.exr", address));
    for m in 0..k - 1 {
        s.push_str(&image(
            &format!("blend_{m}"),
            &format!("blend-{m}.exr"),
            address,
        ));
    }
    for (m, sf) in surfaces.iter().enumerate() {
        s.push_str(&surface(&format!("SR_material_{m}"), sf, gain));
    }
    let black = StandardSurface {
        base: 0.0,
        base_color: [0.0; 3],
        specular: 0.0,
        specular_color: [0.0; 3],
        specular_roughness: 0.5,
        specular_ior: 1.5,
    };
    s.push_str(&surface("SR_black", &black, 1.0));
    // B_{K−1} = SR_{K−1}; B_m = mix(bg SR_m, fg B_{m+1}, u_m).
    let mut inner = format!("SR_material_{}", k - 1);
    for m in (0..k - 1).rev() {
        let name = format!("mix_{m}");
        let _ = writeln!(
            s,
            "  <mix name=\"{name}\" type=\"surfaceshader\">\n    <input name=\"fg\" type=\"surfaceshader\" nodename=\"{inner}\" />\n    <input name=\"bg\" type=\"surfaceshader\" nodename=\"SR_material_{m}\" />\n    <input name=\"mix\" type=\"float\" nodename=\"blend_{m}\" />\n  </mix>"
        );
        inner = name;
    }
    let _ = writeln!(
        s,
        "  <mix name=\"mix_coverage\" type=\"surfaceshader\">\n    <input name=\"fg\" type=\"surfaceshader\" nodename=\"{inner}\" />\n    <input name=\"bg\" type=\"surfaceshader\" nodename=\"SR_black\" />\n    <input name=\"mix\" type=\"float\" nodename=\"coverage\" />\n  </mix>"
    );
    s.push_str("  <surfacematerial name=\"M_spherefit\" type=\"material\">\n    <input name=\"surfaceshader\" type=\"surfaceshader\" nodename=\"mix_coverage\" />\n  </surfacematerial>\n");
    s.push_str("</materialx>\n");
    s
}

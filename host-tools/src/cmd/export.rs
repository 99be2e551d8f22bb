//! `spherefit export RESULT --format gltf|mitsuba|materialx --out DIR [--texture-size N]
//! [scene options]`: the recovered material, converted, in another renderer's format, with
//! the conversion's cost in `DIR/export-report.json` (`docs/export.md`).
//!
//! The scene options are `spherefit render`'s ([`SceneArgs`]), with the same meaning and
//! defaults, so one scene can be rendered by both; the differences, which follow from an
//! export being one scene: every light of the set is in it (render makes one image per light
//! of a `--lights` file or of the result's own lights: their sum is the export's scene), and
//! without `--mesh` the captured sphere is exported as a mesh — the cube sphere whose front
//! face carries the texture's own parameterisation (`texture::cube_sphere_mesh`), at the
//! captured sphere's radius, seen from the capture camera — with the texture (render's
//! captured sphere uses the per-pixel weight map, which no format can hold).
//!
//! `DIR` must not exist or be empty; the export is written into `DIR.partial` and renamed to
//! `DIR` only when complete, so a failed export leaves nothing under `DIR`.

use std::path::PathBuf;

use anyhow::{bail, Context};
use serde_json::json;
use spherefit::ward::Ward;

use super::render::{light_sets, load_mesh, scene_lights, scene_texture, view_spec, SceneArgs};
use crate::export::report::{self, Format};
use crate::export::{check_out_dir, write_staged, ExportScene};
use crate::render::camera::ViewSpec;
use crate::render::mesh::Mesh;
use crate::render::trace::PointLight;
use crate::result::CaptureResult;
use crate::texture::{cube_sphere_mesh, CubeFace, Texture, MAX_SIZE};

/// Arguments of `spherefit export`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// A result directory (material.json, weights.exr, lights.json, scene.json).
    pub result: PathBuf,
    /// The format: gltf (glTF 2.0: .gltf + .bin + PNG textures), mitsuba (Mitsuba 3:
    /// scene.xml with stock BSDFs, and scene-ward.xml with the Ward BRDFs through the Python
    /// plugin ward.py), materialx (a .mtlx standard_surface graph).
    #[arg(long, value_name = "gltf|mitsuba|materialx")]
    pub format: String,
    /// The directory to write (must not exist, or be empty), with export-report.json.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// The texture's side: the result's weight map unwrapped at N (default 512), or the
    /// --texture resampled to N.
    #[arg(long, value_name = "N")]
    pub texture_size: Option<u32>,
    /// The scene (the options of `spherefit render`; every light is in the one scene).
    #[command(flatten)]
    pub scene: SceneArgs,
}

/// The scene of an export, assembled from the options as `spherefit render` assembles its
/// own (module docs for the two differences).
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The mesh, in the scene frame.
    pub mesh: Mesh,
    /// The weight texture.
    pub texture: Texture,
    /// The result's materials.
    pub materials: Vec<Ward>,
    /// Every light of the set, in the scene frame.
    pub lights: Vec<PointLight>,
    /// The camera.
    pub camera: ViewSpec,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
}

impl Prepared {
    /// The scene the writers take.
    pub fn scene(&self) -> ExportScene<'_> {
        ExportScene {
            mesh: &self.mesh,
            texture: &self.texture,
            materials: &self.materials,
            camera: self.camera,
            width: self.width,
            height: self.height,
            lights: &self.lights,
        }
    }
}

/// Reads the result and assembles the scene of `args`.
pub fn prepare(args: &Args) -> anyhow::Result<Prepared> {
    let result = CaptureResult::open(&args.result)?;
    let s = &args.scene;
    let texture = scene_texture(s, &result, args.texture_size)?;
    let set: Vec<_> = light_sets(s, &result)?.into_iter().flatten().collect();
    let lights = scene_lights(&set, &result)?;
    let mesh = match &s.mesh {
        Some(m) => load_mesh(m, s.triangles, s.radius)?,
        None => {
            // 12 n² triangles.
            let n = ((s.triangles as f64 / 12.0).sqrt().ceil() as u32).clamp(1, 2048);
            let mut mesh = cube_sphere_mesh(&CubeFace::of(&result.geometry), n);
            let r = result.geometry.sphere.radius;
            mesh.normalize(r).context("the captured sphere")?;
            mesh
        }
    };
    let (camera, width, height) = view_spec(s, &result)?;
    Ok(Prepared {
        mesh,
        texture,
        materials: result.materials,
        lights,
        camera,
        width,
        height,
    })
}

/// Runs `spherefit export`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let format: Format = args.format.parse().map_err(anyhow::Error::msg)?;
    if let Some(n) = args.texture_size {
        if !(2..=MAX_SIZE).contains(&n) || n % 2 != 0 {
            bail!("--texture-size {n}: the texture side must be even and between 2 and {MAX_SIZE}");
        }
    }
    check_out_dir(&args.out)?;
    let prepared = prepare(args)?;
    let scene = prepared.scene();
    let s = &args.scene;
    let provenance = json!({
        "result": args.result,
        "mesh": s.mesh.as_deref().unwrap_or("the captured sphere (cube sphere, texture on its front face)"),
        "triangles": scene.mesh.triangles().len(),
        "texture": s.texture,
        "tile": s.tile,
        "texture_size": scene.texture.size(),
        "render_equivalent": render_equivalent(args, &scene),
    });
    let report = write_staged(&args.out, |stage| {
        report::export(stage, &scene, format, provenance)
    })?;
    for (m, e) in report.material_rmse.iter().enumerate() {
        println!("material={m} conversion_relative_rmse={e:.4}");
    }
    println!(
        "render_relative_rmse={:.4} pixels={} size={}x{} lights={}",
        report.render_rmse,
        report.render_pixels,
        scene.width,
        scene.height,
        scene.lights.len()
    );
    println!(
        "out={} files={} report={}",
        args.out.display(),
        report.files.len(),
        args.out.join("export-report.json").display()
    );
    Ok(())
}

/// The `spherefit render` command line that renders the exported scene with the Ward
/// material (`None` without `--mesh`: render's captured sphere is not the cube sphere).
/// Vector values are written `--option=value`, so a negative first number is not taken
/// for an option.
fn render_equivalent(args: &Args, scene: &ExportScene<'_>) -> Option<String> {
    let s = &args.scene;
    let mesh = s.mesh.as_ref()?;
    let mut line = format!(
        "spherefit render {} --out IMG.exr --mesh {mesh} --radius {} --triangles {} --texture {}",
        args.result.display(),
        s.radius,
        s.triangles,
        args.out.join("texture.exr").display()
    );
    for l in scene.lights {
        let (p, i) = (l.position(), l.intensity());
        line.push_str(&format!(
            " --light={},{},{}:{},{},{}",
            p[0], p[1], p[2], i[0], i[1], i[2]
        ));
    }
    if let ViewSpec::LookAt {
        eye,
        look_at,
        up,
        fov_deg,
    } = scene.camera
    {
        line.push_str(&format!(
            " --eye={},{},{} --look-at={},{},{} --up={},{},{} --fov={fov_deg}",
            eye[0], eye[1], eye[2], look_at[0], look_at[1], look_at[2], up[0], up[1], up[2]
        ));
    }
    if let Some(size) = &s.size {
        line.push_str(&format!(" --size {size}"));
    }
    Some(line)
}

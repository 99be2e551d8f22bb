//! `spherefit render RESULT --out IMG.exr [...]`: the recovered material under any lights,
//! on the captured sphere itself or on another object (`docs/render.md`).
//!
//! Without `--mesh` it renders the captured sphere from the capture camera with the result's
//! per-pixel weights (the paper's restored spheres, under any lights). With `--mesh` it ray
//! traces the mesh ([`crate::render`]) with the weights from a texture ([`crate::texture`]).
//! Both shade through [`crate::shade::MaterialMix`], the core's Ward code (the fit's model).
//!
//! Frames: a `--lights` file is in the capture camera's frame, like a result's `lights.json`;
//! `--light`, `--eye`, `--look-at` are in the *scene frame*: the capture camera's axes with
//! the origin at the captured sphere's centre (mm for a pinhole rig). A mesh is centred there
//! and scaled to a bounding radius of `--radius` (100).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use spherefit::fit::LightSource;
use spherefit::geometry::Camera;

use crate::render::camera::ViewSpec;
use crate::render::mesh::{Builtin, Mesh, SCENE_RADIUS_MM};
use crate::render::trace::{self, PointLight, RenderOptions, Scene};
use crate::result::{read_lights, CaptureResult};
use crate::shade::{self, MaterialMix, Rendered};
use crate::texture::{Texture, DEFAULT_SIZE};

/// The scene options `spherefit render` and `spherefit export` share (docs/texture.md,
/// docs/export.md): the object, its texture, the lights and the camera, with one meaning and
/// one set of defaults for both, so one scene can be rendered by both.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct SceneArgs {
    /// The object: an OBJ file with texture coordinates, or a built-in `sphere`, `torus`,
    /// `teapot`. Without it: the captured sphere itself, from the capture camera.
    #[arg(long, value_name = "FILE.obj|sphere|torus|teapot")]
    pub mesh: Option<String>,
    /// The weight texture (from `spherefit texture`) for --mesh; without it the result's
    /// weight map is unwrapped at the default size (512).
    #[arg(long, value_name = "TEX.exr")]
    pub texture: Option<PathBuf>,
    /// With --mesh and no --texture: make the unwrapped texture tile seamlessly.
    #[arg(long)]
    pub tile: bool,
    /// Lights in the lights.json format, in the capture camera's frame: one image per
    /// light (IMG-NN). Default, without --light: the result's own lights.json.
    #[arg(long, value_name = "LIGHTS.json", conflicts_with = "light")]
    pub lights: Option<PathBuf>,
    /// A point light at X,Y,Z in the scene frame (mm from the captured sphere's centre),
    /// intensity R,G,B in the result's units (default: the mean of the result's lights).
    /// Repeatable; all --light lights together make one image.
    #[arg(long, value_name = "X,Y,Z[:R,G,B]")]
    pub light: Vec<String>,
    /// Eye position (scene frame) of a look-at camera (needs --mesh). Default: the capture
    /// camera itself.
    #[arg(long, value_name = "X,Y,Z", requires = "mesh")]
    pub eye: Option<String>,
    /// What the look-at camera looks at (scene frame).
    #[arg(long, value_name = "X,Y,Z", default_value = "0,0,0", requires = "eye")]
    pub look_at: String,
    /// The look-at camera's up direction.
    #[arg(long, value_name = "X,Y,Z", default_value = "0,1,0", requires = "eye")]
    pub up: String,
    /// The look-at camera's vertical field of view, degrees (default: the capture
    /// camera's).
    #[arg(long, value_name = "DEG", requires = "eye")]
    pub fov: Option<f64>,
    /// Image size (default: the capture's). With the capture camera the focal lengths scale
    /// with the width and the frame is cropped or extended vertically about the principal
    /// point.
    #[arg(long, value_name = "WxH", requires = "mesh")]
    pub size: Option<String>,
    /// The mesh's bounding radius in the scene (mm).
    #[arg(long, value_name = "R", default_value_t = SCENE_RADIUS_MM)]
    pub radius: f64,
    /// Triangles of a built-in mesh (at least).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_TRIANGLES)]
    pub triangles: usize,
}

/// `--triangles`' default.
pub const DEFAULT_TRIANGLES: usize = 60_000;

impl Default for SceneArgs {
    /// The defaults of the command line (no option given).
    fn default() -> SceneArgs {
        SceneArgs {
            mesh: None,
            texture: None,
            tile: false,
            lights: None,
            light: Vec::new(),
            eye: None,
            look_at: "0,0,0".into(),
            up: "0,1,0".into(),
            fov: None,
            size: None,
            radius: SCENE_RADIUS_MM,
            triangles: DEFAULT_TRIANGLES,
        }
    }
}

/// Arguments of `spherefit render`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// A result directory (material.json, weights.exr, lights.json, scene.json).
    pub result: PathBuf,
    /// The image to write (linear EXR: R, G, B, A = coverage, `unobserved`), plus a
    /// tone-mapped sRGB IMG.png. With several images (a --lights file), IMG-NN.exr/.png.
    #[arg(long, value_name = "IMG.exr")]
    pub out: PathBuf,
    /// The scene.
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Anti-aliasing with --mesh: N×N samples per pixel on a regular grid.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_SUPERSAMPLE)]
    pub supersample: u32,
}

/// `--supersample`'s default.
pub const DEFAULT_SUPERSAMPLE: u32 = 2;

/// Runs `spherefit render`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    check_out(&args.out)?;
    let images = render_images(args)?;
    let paths = shade::write_images(&args.out, &images)?;
    for (p, img) in paths.iter().zip(&images) {
        println!(
            "image={} size={}x{} covered_pixels={} unobserved_pixels={}",
            p.display(),
            img.width,
            img.height,
            img.coverage.iter().filter(|&&c| c > 0.0).count(),
            img.unobserved.iter().filter(|&&u| u > 0.5).count(),
        );
    }
    Ok(())
}

/// The images `spherefit render` with `args` makes (`args.out` unused), one per light set.
pub fn render_images(args: &Args) -> anyhow::Result<Vec<Rendered>> {
    let result = CaptureResult::open(&args.result)?;
    let scene = &args.scene;
    if scene.mesh.is_none() {
        for (given, what) in [
            (scene.texture.is_some(), "--texture"),
            (scene.tile, "--tile"),
        ] {
            if given {
                bail!("{what} needs --mesh: without a mesh the captured sphere is rendered with its own weight map");
            }
        }
    }
    let sets = light_sets(scene, &result)?;
    match &scene.mesh {
        None => Ok(sets
            .iter()
            .map(|lights| shade::captured_sphere(&result, lights))
            .collect()),
        Some(m) => render_mesh(args, &result, m, &sets),
    }
}

impl Args {
    /// The defaults of `spherefit render RESULT --out OUT`.
    pub fn new(result: &Path, out: &Path) -> Args {
        Args {
            result: result.to_path_buf(),
            out: out.to_path_buf(),
            scene: SceneArgs::default(),
            supersample: DEFAULT_SUPERSAMPLE,
        }
    }
}

fn check_out(out: &Path) -> anyhow::Result<()> {
    if out.is_dir() {
        bail!(
            "{}: is a directory; --out names the EXR image to write",
            out.display()
        );
    }
    if out.extension().and_then(|e| e.to_str()) != Some("exr") {
        bail!("{}: --out must name an .exr file", out.display());
    }
    Ok(())
}

/// The lights of each image to render, in the capture camera's frame: all `--light`s as
/// one set, or one set per light of the `--lights` file or of the result's `lights.json`.
pub fn light_sets(
    args: &SceneArgs,
    result: &CaptureResult,
) -> anyhow::Result<Vec<Vec<LightSource>>> {
    if !args.light.is_empty() {
        let default = mean_intensity(&result.lights);
        let c = result.geometry.sphere.center;
        let one = args
            .light
            .iter()
            .map(|s| {
                let (p, i) = parse_light(s, default)?;
                Ok(LightSource::Point {
                    position: [p[0] + c[0], p[1] + c[1], p[2] + c[2]],
                    intensity: i,
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        return Ok(vec![one]);
    }
    let lights = match &args.lights {
        Some(f) => read_lights(f)?,
        None => result.lights.clone(),
    };
    Ok(lights.into_iter().map(|l| vec![l]).collect())
}

fn mean_intensity(lights: &[LightSource]) -> Option<[f64; 3]> {
    let point: Vec<[f64; 3]> = lights
        .iter()
        .filter_map(|l| match l {
            LightSource::Point { intensity, .. } => Some(*intensity),
            _ => None,
        })
        .collect();
    (!point.is_empty()).then(|| {
        let n = point.len() as f64;
        std::array::from_fn(|c| point.iter().map(|i| i[c]).sum::<f64>() / n)
    })
}

/// `X,Y,Z[:R,G,B]`.
pub fn parse_light(s: &str, default: Option<[f64; 3]>) -> anyhow::Result<([f64; 3], [f64; 3])> {
    let (pos, int) = match s.split_once(':') {
        Some((p, i)) => (p, Some(i)),
        None => (s, None),
    };
    let p = parse_vec3(pos).with_context(|| format!("--light {s}: position"))?;
    let i = match int {
        Some(i) => parse_vec3(i).with_context(|| format!("--light {s}: intensity"))?,
        None => default.with_context(|| {
            format!("--light {s}: the result's lights have no intensity to default to; give X,Y,Z:R,G,B")
        })?,
    };
    if i.iter().any(|&x| x < 0.0) {
        bail!("--light {s}: intensity must not be negative");
    }
    Ok((p, i))
}

/// `X,Y,Z`, three finite numbers.
pub fn parse_vec3(s: &str) -> anyhow::Result<[f64; 3]> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != 3 {
        bail!("'{s}': expected three comma-separated numbers");
    }
    let mut out = [0.0; 3];
    for (o, p) in out.iter_mut().zip(&parts) {
        let x: f64 = p
            .trim()
            .parse()
            .with_context(|| format!("'{s}': '{p}' is not a number"))?;
        if !x.is_finite() {
            bail!("'{s}': '{p}' is not finite");
        }
        *o = x;
    }
    Ok(out)
}

fn parse_size(s: &str) -> anyhow::Result<(u32, u32)> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .with_context(|| format!("--size {s}: expected WxH"))?;
    let w: u32 = w.parse().with_context(|| format!("--size {s}: width"))?;
    let h: u32 = h.parse().with_context(|| format!("--size {s}: height"))?;
    if w == 0 || h == 0 || w > 16384 || h > 16384 {
        bail!("--size {s}: each side must be 1..16384");
    }
    Ok((w, h))
}

/// The mesh, built-in or from a file, normalised into the scene.
pub fn load_mesh(name: &str, triangles: usize, radius: f64) -> anyhow::Result<Mesh> {
    if !(radius > 0.0 && radius.is_finite()) {
        bail!("--radius {radius}: must be a positive number");
    }
    let mut mesh = match name.parse::<Builtin>() {
        Ok(b) => b.mesh(triangles.min(5_000_000)),
        Err(unknown) => {
            let p = Path::new(name);
            if p.extension()
                .and_then(|e| e.to_str())
                .map(|e| e.eq_ignore_ascii_case("obj"))
                != Some(true)
            {
                bail!("--mesh {name}: {unknown}, and not an .obj file");
            }
            Mesh::load_obj(p)?
        }
    };
    mesh.normalize(radius)
        .with_context(|| format!("--mesh {name}"))?;
    Ok(mesh)
}

/// The camera and image size the options give: the capture camera (scaled to `--size`), or
/// a look-at camera.
pub fn view_spec(args: &SceneArgs, result: &CaptureResult) -> anyhow::Result<(ViewSpec, u32, u32)> {
    let g = &result.geometry;
    let (w, h) = match &args.size {
        Some(s) => parse_size(s)?,
        None => (g.width, g.height),
    };
    let c = g.sphere.center;
    let spec = match &args.eye {
        None => {
            let camera = match g.camera {
                Camera::Orthographic => Camera::Orthographic,
                Camera::Pinhole(mut k) => {
                    // Square pixels stay square: scaled by the width ratio, the principal
                    // point kept where it was relative to the image's centre.
                    let s = w as f64 / g.width as f64;
                    k.fx *= s;
                    k.fy *= s;
                    k.cx *= s;
                    k.cy = k.cy * s + (h as f64 - g.height as f64 * s) / 2.0;
                    Camera::Pinhole(k)
                }
            };
            if matches!(camera, Camera::Orthographic) && (w, h) != (g.width, g.height) {
                bail!("--size: an orthographic capture camera renders at its own size only");
            }
            ViewSpec::Capture {
                camera,
                translation: [-c[0], -c[1], -c[2]],
            }
        }
        Some(eye) => {
            let fov = match (args.fov, g.camera) {
                (Some(f), _) => f,
                (None, Camera::Pinhole(k)) => {
                    2.0 * (g.height as f64 / 2.0 / k.fy).atan().to_degrees()
                }
                (None, Camera::Orthographic) => 30.0,
            };
            ViewSpec::LookAt {
                eye: parse_vec3(eye).context("--eye")?,
                look_at: parse_vec3(&args.look_at).context("--look-at")?,
                up: parse_vec3(&args.up).context("--up")?,
                fov_deg: fov,
            }
        }
    };
    // Validated here, with the options' names, for every caller.
    spec.view(w, h).context(match spec {
        ViewSpec::LookAt { .. } => "--eye/--look-at/--up/--fov",
        _ => "the capture camera (scene.json)",
    })?;
    Ok((spec, w, h))
}

/// The weight texture of the scene: `--texture` (used as it is, or resampled to `size`),
/// or the result's weight map unwrapped at `size` (default [`DEFAULT_SIZE`]), tiled with
/// `--tile`; its channels must match the result's materials.
pub fn scene_texture(
    args: &SceneArgs,
    result: &CaptureResult,
    size: Option<u32>,
) -> anyhow::Result<Texture> {
    let texture = match &args.texture {
        Some(p) => {
            if args.tile {
                bail!("--tile: the texture {} is used as it is (make a tiled one with `spherefit texture --tile`)", p.display());
            }
            let t = Texture::read_exr(p)?;
            match size {
                Some(n) if n != t.size() => t
                    .resampled(n)
                    .with_context(|| format!("{}: resampled to {n}", p.display()))?,
                _ => t,
            }
        }
        None => {
            let (t, _) = Texture::unwrap(
                &result.weights,
                &result.geometry,
                size.unwrap_or(DEFAULT_SIZE),
            )?;
            if args.tile {
                t.tiled()
            } else {
                t
            }
        }
    };
    if texture.materials() != result.materials.len() {
        bail!(
            "{}: the texture has {} material channels, the result {} materials",
            args.texture
                .as_deref()
                .unwrap_or(Path::new("texture"))
                .display(),
            texture.materials(),
            result.materials.len()
        );
    }
    Ok(texture)
}

/// A light set (capture camera frame) moved into the scene frame (origin at the captured
/// sphere's centre) as the tracer's point lights; distant lights are refused.
pub fn scene_lights(
    set: &[LightSource],
    result: &CaptureResult,
) -> anyhow::Result<Vec<PointLight>> {
    let c = result.geometry.sphere.center;
    set.iter()
        .map(|l| match *l {
            LightSource::Point {
                position,
                intensity,
            } => PointLight::new(
                [position[0] - c[0], position[1] - c[1], position[2] - c[2]],
                intensity,
            )
            .map_err(anyhow::Error::from),
            LightSource::Directional { .. } => bail!(
                "this result's lights are distant (an orthographic photometric set); give point lights with --light X,Y,Z:R,G,B"
            ),
        })
        .collect()
}

fn render_mesh(
    args: &Args,
    result: &CaptureResult,
    mesh_name: &str,
    sets: &[Vec<LightSource>],
) -> anyhow::Result<Vec<Rendered>> {
    let texture = scene_texture(&args.scene, result, None)?;
    let mesh = load_mesh(mesh_name, args.scene.triangles, args.scene.radius)?;
    let scene = Scene::new(mesh);
    let (spec, w, h) = view_spec(&args.scene, result)?;
    let view = spec.view(w, h)?;
    let mix = MaterialMix::new(&result.materials);
    let options = RenderOptions {
        samples_per_side: args.supersample.clamp(1, 16),
        shadows: true,
    };
    let mut out = Vec::new();
    for set in sets {
        let lights = scene_lights(set, result)?;
        let shader = shade::TextureShader::new(&mix, &texture, &lights);
        let img = trace::render(&scene, &lights, &view, &shader, &options);
        out.push(Rendered::from_trace(img));
    }
    Ok(out)
}

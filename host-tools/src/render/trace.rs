//! The tracer: per pixel and sub-sample a primary ray, its closest hit, one shadow ray per
//! point light, and the [`Shader`]'s radiance. Direct lighting only (the paper's imaging
//! model: no interreflection, no ambient).
//!
//! What it guarantees:
//! - **Deterministic**: every pixel is computed on its own, its sub-samples and lights summed
//!   in a fixed order, so the image is the same bits on any number of threads (rayon, over
//!   rows, in whatever pool [`render`] is called from). The shader must be a pure function
//!   of its arguments for this to hold.
//! - **Frames and units**: everything is in the scene frame (`render` module docs) and one
//!   length unit. Radiance is whatever the shader returns, averaged over the pixel's
//!   sub-samples (a box filter; a sub-sample that misses contributes 0). [`Image::coverage`]
//!   is the fraction of sub-samples that hit geometry and [`Image::unobserved`] the fraction
//!   whose hit the shader declined ([`Shader::surface`] returned `None`: "no texture data
//!   here"), so `unobserved ≤ coverage`.
//! - **Normals** ([`ShadingPoint`]): the geometric normal is the triangle's, flipped to the
//!   viewer's side when the ray meets its back (by winding; `back_face` says so); the
//!   shading normal is the interpolated vertex normal, flipped into the same hemisphere as
//!   the geometric normal (so OBJ files whose normals disagree with their winding still
//!   shade the visible side), or the geometric normal where the vertex normals cancel. The
//!   view vector is the unit vector from the hit toward the viewer (−ray direction).
//! - **Lights and shadows**: a light on the far side of the triangle's plane from the viewer
//!   lights nothing (no shadow ray is cast). Otherwise a shadow ray starts at the hit point
//!   moved [`SHADOW_OFFSET`] × the mesh's largest |coordinate| along the (viewer-side)
//!   geometric normal and ends that far short of the light; any hit in between shadows the
//!   point. The shader is called only for unshadowed lights, with the unit direction and
//!   distance from the hit point to the light.
//!
//! Smooth shading normals on a coarse mesh can say "lit" where the flat triangles say
//! "shadowed" (the shadow-terminator artefact of every triangle tracer); refine the mesh.

use rayon::prelude::*;

use super::bvh::{Bvh, Hit, Ray};
use super::camera::View;
use super::mesh::Mesh;
use super::v3;

/// The shadow ray's offset from the surface, relative to the mesh's largest |coordinate|.
/// A hit point carries rounding of a few ulps of that scale (~1e-16 relative); 1e-7 is nine
/// orders above it, so no surface shadows itself, and 10 nm on a 100 mm scene, so no
/// shadow visibly detaches from its occluder.
pub const SHADOW_OFFSET: f64 = 1e-7;

/// An isotropic point light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointLight {
    position: [f64; 3],
    intensity: [f64; 3],
}

/// Why a light is not usable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum LightError {
    /// A position or intensity component is NaN or infinite.
    NonFinite,
    /// An intensity component is negative.
    NegativeIntensity,
}

impl std::fmt::Display for LightError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            LightError::NonFinite => "a light's position or intensity is NaN or infinite",
            LightError::NegativeIntensity => "a light's intensity is negative",
        })
    }
}

impl std::error::Error for LightError {}

impl PointLight {
    /// A light at `position` (scene frame) with RGB `intensity` (radiant intensity, so the
    /// irradiance at distance r facing it is intensity / r²).
    pub fn new(position: [f64; 3], intensity: [f64; 3]) -> Result<PointLight, LightError> {
        if !v3::is_finite(position) || !v3::is_finite(intensity) {
            return Err(LightError::NonFinite);
        }
        if intensity.iter().any(|c| *c < 0.0) {
            return Err(LightError::NegativeIntensity);
        }
        Ok(PointLight {
            position,
            intensity,
        })
    }
    /// Position (scene frame).
    pub fn position(&self) -> [f64; 3] {
        self.position
    }
    /// RGB intensity.
    pub fn intensity(&self) -> [f64; 3] {
        self.intensity
    }
}

/// A surface point seen by a primary ray (see the module docs for the normals' sides).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShadingPoint {
    /// The hit point (the barycentric mix of the triangle's corners).
    pub position: [f64; 3],
    /// Unit shading normal, in the geometric normal's hemisphere.
    pub normal: [f64; 3],
    /// Unit geometric (triangle) normal, on the viewer's side.
    pub geometric_normal: [f64; 3],
    /// Interpolated texture coordinates.
    pub uv: [f64; 2],
    /// Unit vector toward the viewer.
    pub view: [f64; 3],
    /// The mesh triangle hit.
    pub triangle: u32,
    /// The ray met the triangle's back (by winding) and the normals were flipped.
    pub back_face: bool,
}

/// One unshadowed light as seen from a [`ShadingPoint`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Incident {
    /// The light's index in the slice given to [`render`].
    pub light: usize,
    /// Unit vector from the point toward the light.
    pub direction: [f64; 3],
    /// Distance from the point to the light.
    pub distance: f64,
    /// The light's RGB intensity (irradiance facing it: intensity / distance²).
    pub intensity: [f64; 3],
}

/// The material: radiance toward the viewer for one light at a surface point.
///
/// The tracer calls [`Shader::surface`] once per hit (look the texture up there) and then
/// [`Shader::shade`] once per unshadowed light with what it returned, from many threads
/// at once (hence `Sync`). Both borrow their arguments for the call only.
pub trait Shader: Sync {
    /// What the shader needs per hit, shared by all lights (e.g. the texture's weights at
    /// the point's UV).
    type Surface;
    /// The per-hit data, or `None` when the point has no valid texture data: the sample
    /// then adds no radiance and counts toward [`Image::unobserved`].
    fn surface(&self, point: &ShadingPoint) -> Option<Self::Surface>;
    /// Radiance (RGB) toward `point.view` due to `light`, which reaches the point unshadowed
    /// (the shader applies the cosine and 1/r² itself, and clamps what it must).
    fn shade(&self, point: &ShadingPoint, surface: &Self::Surface, light: &Incident) -> [f64; 3];
}

/// A mesh and its hierarchy.
#[derive(Debug, Clone)]
pub struct Scene {
    mesh: Mesh,
    bvh: Bvh,
    offset: f64,
}

impl Scene {
    /// Builds the SAH hierarchy over `mesh`.
    pub fn new(mesh: Mesh) -> Scene {
        let bvh = Bvh::build(&mesh);
        Self::with_bvh(mesh, bvh)
    }

    /// The same scene traced by brute force (one leaf of every triangle): the baseline for
    /// tests and benchmarks.
    pub fn brute_force(mesh: Mesh) -> Scene {
        let bvh = Bvh::single_leaf(&mesh);
        Self::with_bvh(mesh, bvh)
    }

    fn with_bvh(mesh: Mesh, bvh: Bvh) -> Scene {
        let offset = SHADOW_OFFSET * mesh.coordinate_scale();
        Scene { mesh, bvh, offset }
    }

    /// The mesh.
    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    /// The hierarchy.
    pub fn bvh(&self) -> &Bvh {
        &self.bvh
    }

    /// The surface point where `ray` first meets the mesh, seen from the ray's origin side.
    pub fn hit(&self, ray: &Ray) -> Option<ShadingPoint> {
        let hit = self.bvh.closest(ray)?;
        Some(self.shading_point(ray, &hit))
    }

    fn shading_point(&self, ray: &Ray, hit: &Hit) -> ShadingPoint {
        let t = hit.triangle as usize;
        let [ia, ib, ic] = self.mesh.triangles()[t].map(|i| i as usize);
        let [a, b, c] = self.mesh.corners(t);
        let w = hit.barycentric;
        let position = v3::lerp3(a, b, c, w);
        let dir = v3::normalized(ray.dir).unwrap_or([0.0, 0.0, -1.0]);
        let view = v3::neg(dir);
        let face = v3::cross(v3::sub(b, a), v3::sub(c, a));
        let mut geometric = v3::normalized(face).unwrap_or(view);
        let back_face = v3::dot(geometric, view) < 0.0;
        if back_face {
            geometric = v3::neg(geometric);
        }
        let n = self.mesh.normals();
        let mixed = v3::lerp3(n[ia], n[ib], n[ic], w);
        // Cancelling or missing vertex normals (length well below 1): the face's.
        let mut normal = if v3::norm(mixed) > 1e-6 {
            v3::normalized(mixed).unwrap_or(geometric)
        } else {
            geometric
        };
        if v3::dot(normal, geometric) < 0.0 {
            normal = v3::neg(normal);
        }
        let uv = self.mesh.uvs();
        let uv = [
            uv[ia][0] * w[0] + uv[ib][0] * w[1] + uv[ic][0] * w[2],
            uv[ia][1] * w[0] + uv[ib][1] * w[1] + uv[ic][1] * w[2],
        ];
        ShadingPoint {
            position,
            normal,
            geometric_normal: geometric,
            uv,
            view,
            triangle: hit.triangle,
            back_face,
        }
    }
}

/// How to render.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderOptions {
    /// s: each pixel takes s × s sub-samples on a regular grid, at
    /// (i + (a + ½)/s, j + (b + ½)/s) for a, b in 0..s (deterministic; s = 1 is the pixel
    /// centre). 0 is taken as 1.
    pub samples_per_side: u32,
    /// Cast shadow rays (off: every light on the visible side of the triangle counts).
    pub shadows: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            samples_per_side: 1,
            shadows: true,
        }
    }
}

/// Rays cast by a render.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RayCounts {
    /// One per sub-sample.
    pub primary: u64,
    /// One per (hit, light on the visible side) with shadows on.
    pub shadow: u64,
}

/// A rendered image, row-major from the top-left pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Linear RGB radiance (the shader's units), 0 where nothing was hit.
    pub rgb: Vec<[f32; 3]>,
    /// Fraction of each pixel's sub-samples that hit geometry.
    pub coverage: Vec<f32>,
    /// Fraction of each pixel's sub-samples whose hit had no valid texture data.
    pub unobserved: Vec<f32>,
    /// What was cast.
    pub rays: RayCounts,
}

struct Row {
    rgb: Vec<[f32; 3]>,
    coverage: Vec<f32>,
    unobserved: Vec<f32>,
    rays: RayCounts,
}

/// Renders `scene` under `lights` through `view` with `shader` (module docs), in parallel on
/// the current rayon pool.
pub fn render<S: Shader>(
    scene: &Scene,
    lights: &[PointLight],
    view: &View,
    shader: &S,
    options: &RenderOptions,
) -> Image {
    let (width, height) = (view.width(), view.height());
    let rows: Vec<Row> = (0..height)
        .into_par_iter()
        .map(|j| render_row(scene, lights, view, shader, options, j))
        .collect();
    let n = width as usize * height as usize;
    let mut image = Image {
        width,
        height,
        rgb: Vec::with_capacity(n),
        coverage: Vec::with_capacity(n),
        unobserved: Vec::with_capacity(n),
        rays: RayCounts::default(),
    };
    for row in rows {
        image.rgb.extend(row.rgb);
        image.coverage.extend(row.coverage);
        image.unobserved.extend(row.unobserved);
        image.rays.primary += row.rays.primary;
        image.rays.shadow += row.rays.shadow;
    }
    image
}

fn render_row<S: Shader>(
    scene: &Scene,
    lights: &[PointLight],
    view: &View,
    shader: &S,
    options: &RenderOptions,
    j: u32,
) -> Row {
    let s = options.samples_per_side.max(1);
    let per_pixel = f64::from(s) * f64::from(s);
    let width = view.width() as usize;
    let mut row = Row {
        rgb: Vec::with_capacity(width),
        coverage: Vec::with_capacity(width),
        unobserved: Vec::with_capacity(width),
        rays: RayCounts::default(),
    };
    for i in 0..view.width() {
        let mut sum = [0.0f64; 3];
        let (mut covered, mut unobserved) = (0u32, 0u32);
        for b in 0..s {
            for a in 0..s {
                let x = f64::from(i) + (f64::from(a) + 0.5) / f64::from(s);
                let y = f64::from(j) + (f64::from(b) + 0.5) / f64::from(s);
                let ray = view.ray(x, y);
                row.rays.primary += 1;
                let Some(point) = scene.hit(&ray) else {
                    continue;
                };
                covered += 1;
                let Some(surface) = shader.surface(&point) else {
                    unobserved += 1;
                    continue;
                };
                for (index, light) in lights.iter().enumerate() {
                    if let Some(incident) =
                        incident(scene, &point, index, light, options, &mut row.rays)
                    {
                        sum = v3::add(sum, shader.shade(&point, &surface, &incident));
                    }
                }
            }
        }
        row.rgb.push(sum.map(|c| (c / per_pixel) as f32));
        row.coverage.push((f64::from(covered) / per_pixel) as f32);
        row.unobserved
            .push((f64::from(unobserved) / per_pixel) as f32);
    }
    row
}

/// The light as seen from `point`, or `None` when it is behind the visible face or shadowed.
fn incident(
    scene: &Scene,
    point: &ShadingPoint,
    index: usize,
    light: &PointLight,
    options: &RenderOptions,
    rays: &mut RayCounts,
) -> Option<Incident> {
    let to_light = v3::sub(light.position, point.position);
    let distance = v3::norm(to_light);
    let direction = v3::normalized(to_light)?;
    if !(v3::dot(direction, point.geometric_normal) > 0.0) {
        return None;
    }
    if options.shadows {
        let origin = v3::add(
            point.position,
            v3::scale(point.geometric_normal, scene.offset),
        );
        let to = v3::sub(light.position, origin);
        let reach = v3::norm(to);
        let shadow = Ray {
            origin,
            dir: v3::scale(to, 1.0 / reach),
            t_min: 0.0,
            t_max: reach - scene.offset,
        };
        rays.shadow += 1;
        if shadow.t_max > 0.0 && scene.bvh.any_hit(&shadow) {
            return None;
        }
    }
    Some(Incident {
        light: index,
        direction,
        distance,
        intensity: light.intensity,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::mesh::{self, SCENE_RADIUS_MM};
    use crate::render::v3::V3;

    /// A Lambertian surface of albedo `albedo`; optionally declines points with u > ½.
    struct Lambert {
        albedo: f64,
        half_unobserved: bool,
    }

    impl Shader for Lambert {
        type Surface = ();
        fn surface(&self, p: &ShadingPoint) -> Option<()> {
            if self.half_unobserved && p.uv[0] > 0.5 {
                None
            } else {
                Some(())
            }
        }
        fn shade(&self, p: &ShadingPoint, _: &(), l: &Incident) -> [f64; 3] {
            let cos = v3::dot(p.normal, l.direction).max(0.0);
            let e = self.albedo / std::f64::consts::PI * cos / (l.distance * l.distance);
            l.intensity.map(|i| i * e)
        }
    }

    const LAMBERT: Lambert = Lambert {
        albedo: 1.0,
        half_unobserved: false,
    };

    /// The analytic sphere (centre 0, radius r): first hit along the ray.
    fn sphere_hit(ray: &Ray, r: f64) -> Option<V3> {
        let (o, d) = (ray.origin, ray.dir);
        let b = v3::dot(o, d);
        let c = v3::dot(o, o) - r * r;
        let disc = b * b - c;
        if disc < 0.0 {
            return None;
        }
        let t = -b - disc.sqrt();
        (t > 0.0).then(|| v3::add(o, v3::scale(d, t)))
    }

    /// Sphere pixels compared where the analytic normal faces the viewer at least this much:
    /// the silhouette band, where a ray meets the mesh far from where it meets the sphere
    /// (or only one of them), is left out.
    const MIN_VIEW_COS: f64 = 0.3;

    #[test]
    fn lambert_on_a_fine_sphere_mesh_matches_the_analytic_sphere() {
        let mut mesh = mesh::uv_sphere(128, 256);
        mesh.normalize(SCENE_RADIUS_MM).unwrap();
        let r = SCENE_RADIUS_MM;
        // The tessellation's error, from the mesh itself: every triangle's plane is at
        // least r_in from the centre, and its face normal is within `face_angle` of its
        // vertices' normals.
        let (mut r_in, mut face_angle) = (f64::INFINITY, 0.0f64);
        for t in 0..mesh.triangles().len() {
            let [a, b, c] = mesh.corners(t);
            let n = v3::normalized(v3::cross(v3::sub(b, a), v3::sub(c, a))).unwrap();
            r_in = r_in.min(v3::dot(n, a).abs());
            for i in mesh.triangles()[t] {
                let cos = v3::dot(n, mesh.normals()[i as usize]).min(1.0);
                face_angle = face_angle.max(cos.acos());
            }
        }
        let scene = Scene::new(mesh);
        let light_pos = [300.0, 250.0, 350.0];
        let intensity = 1e5;
        let light = PointLight::new(light_pos, [intensity; 3]).unwrap();
        let view =
            View::look_at([0.0, 0.0, 400.0], [0.0; 3], [0.0, 1.0, 0.0], 35.0, 96, 96).unwrap();
        let image = render(&scene, &[light], &view, &LAMBERT, &RenderOptions::default());

        // Along a ray at incidence cos ≥ MIN_VIEW_COS the mesh hit lies at most dt beyond
        // the sphere hit (|p|² ≥ r_in² on the mesh), so the normals (radial on both: the
        // sphere's vertex normals are its positions) differ by at most dt / r_in, the light
        // direction by dt / d_min and 1/d² by a factor (1 + dt/d_min)².
        let dt = (r * r - r_in * r_in) / (r * MIN_VIEW_COS);
        let d_min = v3::norm(light_pos) - r - dt;
        let angle = dt / r_in + dt / d_min;
        let scale = intensity / std::f64::consts::PI / (d_min * d_min);
        let tolerance = scale * (angle + (1.0 + dt / d_min).powi(2) - 1.0);
        // Where the engine's flat face turns from the light (it casts no light there) the
        // analytic cosine is below face_angle + angle: that band is left out too.
        let terminator = face_angle + angle;

        let (mut compared, mut worst) = (0, 0.0f64);
        for j in 0..96u32 {
            for i in 0..96u32 {
                let k = (j * 96 + i) as usize;
                let ray = view.ray(f64::from(i) + 0.5, f64::from(j) + 0.5);
                let analytic = sphere_hit(&ray, r);
                let view_cos = analytic.map_or(0.0, |p| -v3::dot(v3::scale(p, 1.0 / r), ray.dir));
                if view_cos < MIN_VIEW_COS {
                    continue;
                }
                assert_eq!(image.coverage[k], 1.0, "pixel {i},{j} should hit the mesh");
                let p = analytic.unwrap();
                let n = v3::scale(p, 1.0 / r);
                let l = v3::sub(light_pos, p);
                let cos = v3::dot(n, v3::normalized(l).unwrap());
                if cos.abs() < terminator {
                    continue;
                }
                let want = intensity / std::f64::consts::PI * cos.max(0.0) / v3::dot(l, l);
                let got = f64::from(image.rgb[k][0]);
                // f32 output: its rounding on top.
                let err = (got - want).abs() - want * f64::from(f32::EPSILON);
                worst = worst.max(err);
                compared += 1;
            }
        }
        assert!(compared > 3000, "{compared} pixels compared");
        assert!(
            worst <= tolerance,
            "worst {worst:.3e} > tolerance {tolerance:.3e} (dt {dt:.3e}, r_in {r_in})"
        );
        // The bound is not vacuous: it is under 1% of the brightest pixel.
        assert!(tolerance < 0.01 * scale, "{tolerance} vs {scale}");
    }

    /// The shadow scene: a floor at y = 0 (±100), a 20 × 20 occluder at y = 30 and a light
    /// at (40, 90, 0), seen from straight above.
    fn shadow_scene() -> (Scene, PointLight, View) {
        let positions = vec![
            [-100.0, 0.0, -100.0],
            [100.0, 0.0, -100.0],
            [100.0, 0.0, 100.0],
            [-100.0, 0.0, 100.0],
            [-10.0, 30.0, -10.0],
            [10.0, 30.0, -10.0],
            [10.0, 30.0, 10.0],
            [-10.0, 30.0, 10.0],
        ];
        let triangles = vec![[0, 2, 1], [0, 3, 2], [4, 6, 5], [4, 7, 6]];
        let mesh = Mesh::new(positions, None, vec![[0.0; 2]; 8], triangles).unwrap();
        let light = PointLight::new([40.0, 90.0, 0.0], [1e4; 3]).unwrap();
        let view = View::look_at(
            [0.0, 300.0, 0.0],
            [0.0; 3],
            [0.0, 0.0, -1.0],
            40.0,
            120,
            120,
        )
        .unwrap();
        (Scene::new(mesh), light, view)
    }

    /// Geometry decides within this distance of an edge (mm): pixels there are not judged.
    const EDGE_MARGIN: f64 = 1e-6;

    #[test]
    fn a_small_occluder_casts_its_shadow_where_geometry_says() {
        let (scene, light, view) = shadow_scene();
        let image = render(&scene, &[light], &view, &LAMBERT, &RenderOptions::default());
        let inside = |x: f64, z: f64, m: f64| x.abs() < 10.0 - m && z.abs() < 10.0 - m;
        let outside = |x: f64, z: f64, m: f64| x.abs() > 10.0 + m || z.abs() > 10.0 + m;
        let lp = light.position();
        let (mut shadowed, mut lit, mut on_top) = (Vec::new(), 0, 0);
        for j in 0..view.height() {
            for i in 0..view.width() {
                let k = (j * view.width() + i) as usize;
                let ray = view.ray(f64::from(i) + 0.5, f64::from(j) + 0.5);
                let got = f64::from(image.rgb[k][1]);
                // Through the occluder's plane first.
                let t30 = (30.0 - ray.origin[1]) / ray.dir[1];
                let q = v3::add(ray.origin, v3::scale(ray.dir, t30));
                if inside(q[0], q[2], EDGE_MARGIN) {
                    on_top += 1;
                    assert!(got > 0.0, "occluder pixel {i},{j} is lit from above");
                    continue;
                }
                if !outside(q[0], q[2], EDGE_MARGIN) {
                    continue;
                }
                let t0 = -ray.origin[1] / ray.dir[1];
                let p = v3::add(ray.origin, v3::scale(ray.dir, t0));
                if p[0].abs() > 100.0 || p[2].abs() > 100.0 {
                    continue;
                }
                // The segment to the light crosses y = 30 a third of the way up.
                let c = v3::add(p, v3::scale(v3::sub(lp, p), 30.0 / 90.0));
                if inside(c[0], c[2], EDGE_MARGIN) {
                    shadowed.push(k);
                    assert_eq!(got, 0.0, "pixel {i},{j} at {p:?} should be in shadow");
                } else if outside(c[0], c[2], EDGE_MARGIN) {
                    lit += 1;
                    let l = v3::sub(lp, p);
                    let want = 1e4 / std::f64::consts::PI * (l[1] / v3::norm(l)) / v3::dot(l, l);
                    // f32 output rounding, plus f64 hit-point rounding far below it.
                    assert!(
                        (got - want).abs() <= 2.0 * want * f64::from(f32::EPSILON),
                        "pixel {i},{j}: {got} vs {want}"
                    );
                }
            }
        }
        // The shadow is partly hidden under the occluder but a band of it shows.
        let n_shadowed = shadowed.len();
        assert!(
            n_shadowed > 200 && lit > 5000 && on_top > 100,
            "{n_shadowed} {lit} {on_top}"
        );
        // Without shadow rays the same pixels are lit.
        let unshadowed = render(
            &scene,
            &[light],
            &view,
            &LAMBERT,
            &RenderOptions {
                shadows: false,
                ..Default::default()
            },
        );
        assert_eq!(unshadowed.rays.shadow, 0);
        assert!(shadowed.iter().all(|&k| unshadowed.rgb[k][1] > 0.0));
        assert!(image.rays.shadow > 0);
    }

    #[test]
    fn lights_behind_the_face_cast_no_shadow_ray_and_back_faces_flip() {
        let (scene, _, view) = shadow_scene();
        // Under the floor: nothing seen from above is lit, and no shadow ray is cast.
        let below = PointLight::new([0.0, -50.0, 0.0], [1e4; 3]).unwrap();
        let image = render(&scene, &[below], &view, &LAMBERT, &RenderOptions::default());
        assert!(image.rgb.iter().all(|c| *c == [0.0; 3]));
        assert_eq!(image.rays.shadow, 0);
        // From below, the floor's back: its normals face down, toward the viewer.
        let ray = Ray {
            origin: [50.0, -10.0, 50.0],
            dir: [0.0, 1.0, 0.0],
            t_min: 0.0,
            t_max: f64::INFINITY,
        };
        let p = scene.hit(&ray).unwrap();
        assert!(p.back_face);
        assert_eq!(p.geometric_normal, [0.0, -1.0, 0.0]);
        assert_eq!(p.normal, [0.0, -1.0, 0.0]);
        assert_eq!(p.view, [0.0, -1.0, 0.0]);
        assert_eq!(p.position, [50.0, 0.0, 50.0]);
    }

    #[test]
    fn coverage_and_unobserved_fractions() {
        let mut mesh = mesh::uv_sphere(32, 64);
        mesh.normalize(SCENE_RADIUS_MM).unwrap();
        let scene = Scene::new(mesh);
        let light = PointLight::new([0.0, 0.0, 500.0], [1.0; 3]).unwrap();
        let view =
            View::look_at([0.0, 0.0, 400.0], [0.0; 3], [0.0, 1.0, 0.0], 40.0, 40, 40).unwrap();
        let shader = Lambert {
            albedo: 1.0,
            half_unobserved: true,
        };
        let options = RenderOptions {
            samples_per_side: 3,
            shadows: true,
        };
        let image = render(&scene, &[light], &view, &shader, &options);
        assert_eq!(image.rays.primary, 40 * 40 * 9);
        let ninths = |f: f32| (f * 9.0 - (f * 9.0).round()).abs() < 1e-5;
        let mut partial = 0;
        for k in 0..image.rgb.len() {
            let (c, u) = (image.coverage[k], image.unobserved[k]);
            assert!(ninths(c) && ninths(u) && u <= c);
            if c > 0.0 && c < 1.0 {
                partial += 1;
            }
            if c == 0.0 {
                assert_eq!(image.rgb[k], [0.0; 3]);
            }
            if u == c && c > 0.0 {
                // Everything seen was declined: no radiance.
                assert_eq!(image.rgb[k], [0.0; 3]);
            }
        }
        // Silhouette pixels are partly covered; u > ½ is the sphere's +x half as seen from
        // the front.
        assert!(partial > 20, "{partial}");
        let left = (20 * 40 + 8) as usize;
        let right = (20 * 40 + 31) as usize;
        assert_eq!((image.unobserved[right], image.coverage[right]), (1.0, 1.0));
        assert_eq!(image.unobserved[left], 0.0);
        assert!(image.rgb[left][0] > 0.0);
    }

    #[test]
    fn same_bits_on_one_and_two_threads() {
        let mut pot = mesh::teapot(8);
        pot.normalize(SCENE_RADIUS_MM).unwrap();
        let scene = Scene::new(pot);
        let lights = [
            PointLight::new([200.0, 300.0, 250.0], [1e5, 8e4, 6e4]).unwrap(),
            PointLight::new([-250.0, 100.0, 150.0], [3e4; 3]).unwrap(),
        ];
        let view =
            View::look_at([0.0, 80.0, 350.0], [0.0; 3], [0.0, 1.0, 0.0], 40.0, 64, 48).unwrap();
        let options = RenderOptions {
            samples_per_side: 2,
            shadows: true,
        };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| render(&scene, &lights, &view, &LAMBERT, &options))
        };
        let (one, two) = (run(1), run(2));
        let bits = |im: &Image| -> Vec<u32> {
            im.rgb
                .iter()
                .flatten()
                .chain(&im.coverage)
                .chain(&im.unobserved)
                .map(|x| x.to_bits())
                .collect()
        };
        assert_eq!(bits(&one), bits(&two));
        assert_eq!(one.rays, two.rays);
        // Something was rendered, and shadowed: the spout and handle shadow the body.
        let lit = one.rgb.iter().filter(|c| c[0] > 0.0).count();
        assert!(lit > 250, "{lit} lit pixels");
        assert!(one.rays.shadow > 0);
    }
}

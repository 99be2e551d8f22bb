//! The synthetic scene: every parameter `spherefit synth` renders from, the two built-in
//! presets (`stripes`, `marble`) and the TOML scene-file loader.
//!
//! Units: millimetres for positions and sizes, camera frame (x right, y up, z toward the
//! viewer; the scene is at negative z), degrees for angles, seconds for exposure times.
//! Light intensity is in radiance units × mm², so the irradiance at a point is
//! `intensity / r²` with `r` in millimetres (the same numbers as `truth/lights.json`).
//!
//! A scene file is the preset named by its `preset` key (default `stripes`) with the file's
//! fields laid over it; unknown fields and out-of-range values are refused with the file,
//! the field and toml's line/column.

use std::path::Path;

use serde::{Deserialize, Deserializer, Serialize};
use spherefit::ward::Ward;

/// The two built-in scenes; a scene file starts from one of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// A wooden sphere: two woods in rings (stripes on the visible cap).
    Stripes,
    /// A marble sphere: a pale stone with dark veins.
    Marble,
}

/// Everything the renderer needs. [`Scene::preset`] gives the built-in values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scene {
    /// Scene files only: the preset the unspecified fields come from.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preset: Option<Preset>,
    /// Seed of the sensor noise (shot and read noise). The texture has its own seed.
    pub seed: u64,
    /// Pinhole camera.
    pub camera: CameraSpec,
    /// The target sphere and its two materials.
    pub target: TargetSpec,
    /// The shiny calibration balls (the paper uses three).
    pub balls: Vec<BallSpec>,
    /// The Lambertian gray card.
    pub card: CardSpec,
    /// The point light on the arm.
    pub light: LightSpec,
    /// The camera response (a logistic S-curve in log exposure, per channel).
    pub response: ResponseSpec,
    /// The exposure bracket taken at every light position.
    pub exposures: ExposureSpec,
    /// Sensor noise.
    pub noise: NoiseSpec,
}

/// Pinhole camera at the origin looking down −z; square pixels, principal point at the
/// image centre, no distortion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSpec {
    /// Image width, pixels.
    #[serde(deserialize_with = "positive_u32")]
    pub width: u32,
    /// Image height, pixels.
    #[serde(deserialize_with = "positive_u32")]
    pub height: u32,
    /// Lens focal length, mm.
    #[serde(deserialize_with = "positive")]
    pub lens_mm: f64,
    /// Sensor width, mm; `fx = fy = lens_mm / sensor_width_mm · width`.
    #[serde(deserialize_with = "positive")]
    pub sensor_width_mm: f64,
    /// Lens distortion, OpenCV's k1 k2 p1 p2 k3 (normalised coordinates, OpenCV frame);
    /// default none.
    pub dist: [f64; 5],
}

/// An isotropic Ward material as written in scene files and `truth/material.json`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WardSpec {
    /// Diffuse albedo per channel.
    #[serde(deserialize_with = "albedo3")]
    pub rho_d: [f64; 3],
    /// Specular albedo per channel.
    #[serde(deserialize_with = "albedo3")]
    pub rho_s: [f64; 3],
    /// Roughness (RMS slope).
    #[serde(deserialize_with = "positive")]
    pub beta: f64,
}

impl From<WardSpec> for Ward {
    fn from(w: WardSpec) -> Ward {
        Ward {
            rho_d: w.rho_d,
            rho_s: w.rho_s,
            beta: w.beta,
        }
    }
}

/// The target sphere.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TargetSpec {
    /// Centre, mm.
    #[serde(deserialize_with = "in_front")]
    pub centre_mm: [f64; 3],
    /// Radius, mm.
    #[serde(deserialize_with = "positive")]
    pub radius_mm: f64,
    /// Material 0 and material 1 (weights `m0`, `m1`).
    pub materials: [WardSpec; 2],
    /// The weight texture mixing them.
    pub texture: TextureSpec,
}

/// Which weight pattern the texture draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TextureKind {
    /// Wood-like rings around `axis`: material 0 and 1 alternate.
    Stripes,
    /// Marble: material 1 in thin turbulent veins across a material-0 base.
    Marble,
}

/// The weight texture, defined on the sphere's surface (unit-sphere coordinates about its
/// centre, camera-frame axes). See `docs/synth.md` for the formulas.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TextureSpec {
    /// The pattern.
    pub kind: TextureKind,
    /// Seed of the texture's value noise (independent of the sensor-noise seed).
    pub seed: u64,
    /// Ring axis (stripes) or vein direction (marble); normalised on use.
    #[serde(deserialize_with = "nonzero3")]
    pub axis: [f64; 3],
    /// Rings (stripes) or vein bands (marble) per sphere radius.
    #[serde(deserialize_with = "positive")]
    pub frequency: f64,
    /// Noise displacement of the pattern, in periods.
    #[serde(deserialize_with = "non_negative")]
    pub warp: f64,
    /// Fraction of each period that is a transition between the materials (0..1); the rest
    /// is pure material 0 or 1.
    #[serde(deserialize_with = "unit_open")]
    pub transition: f64,
    /// How much the shading factor darkens at most (0..1): `γ = shade · t`, shade ≤ 1.
    #[serde(deserialize_with = "unit_closed")]
    pub shading: f64,
    /// Fraction of the surface (roughly) left unshaded (shade = 1), 0..1.
    #[serde(deserialize_with = "unit_closed")]
    pub unshaded: f64,
}

/// A shiny calibration ball.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BallSpec {
    /// Centre, mm.
    #[serde(deserialize_with = "in_front")]
    pub centre_mm: [f64; 3],
    /// Radius, mm.
    #[serde(deserialize_with = "positive")]
    pub radius_mm: f64,
    /// Its (shiny) material.
    pub material: WardSpec,
}

/// The Lambertian gray card: a square.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CardSpec {
    /// Centre, mm.
    #[serde(deserialize_with = "in_front")]
    pub centre_mm: [f64; 3],
    /// Normal (toward the camera side); normalised on use.
    #[serde(deserialize_with = "nonzero3")]
    pub normal: [f64; 3],
    /// Direction of the card's "up" edge; made orthogonal to the normal on use.
    #[serde(deserialize_with = "nonzero3")]
    pub up: [f64; 3],
    /// Side length, mm.
    #[serde(deserialize_with = "positive")]
    pub size_mm: f64,
    /// Diffuse albedo (0.18).
    #[serde(deserialize_with = "unit_closed")]
    pub albedo: f64,
}

/// The point light on the arm: an arc of radius `radius_mm` about `pivot_mm` at a fixed
/// elevation; arm angle θ (the commanded position, degrees) is the azimuth from the
/// camera direction (+z) toward +x. Position = pivot + R·(sin θ cos e, sin e, cos θ cos e).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LightSpec {
    /// Number of arm positions, evenly spaced from `start_deg` to `end_deg` (ignored when
    /// `commanded_deg` is given).
    #[serde(deserialize_with = "positive_usize")]
    pub count: usize,
    /// First arm angle, degrees.
    pub start_deg: f64,
    /// Last arm angle, degrees.
    pub end_deg: f64,
    /// Explicit arm angles, degrees (overrides count/start/end).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub commanded_deg: Option<Vec<f64>>,
    /// Elevation of the arc above the pivot, degrees.
    pub elevation_deg: f64,
    /// Arc radius, mm.
    #[serde(deserialize_with = "positive")]
    pub radius_mm: f64,
    /// Arc centre, mm; default: the target's centre.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pivot_mm: Option<[f64; 3]>,
    /// Intensity per channel, radiance units × mm².
    #[serde(deserialize_with = "non_negative3")]
    pub intensity: [f64; 3],
    /// Stray light: irradiance per channel from a uniform, unshadowed environment, added
    /// at every position to every object as `(ρd + ρs) / π · ambient` (exact for the
    /// Lambertian part; Ward's lobe reflects ≈ ρs of it). Default 0: the imaging model
    /// `I · BRDF · cos θi / r²` is then exact; > 0 makes the unlit limbs faintly visible.
    #[serde(deserialize_with = "non_negative3")]
    pub ambient: [f64; 3],
    /// Radiance of the background (the black curtain) per channel; default 0.
    #[serde(deserialize_with = "non_negative3")]
    pub background: [f64; 3],
}

/// Camera response per channel: code `z = 255 / (1 + exp(−(ln X − ln_mid)/width))` for
/// sensor exposure `X = radiance × seconds`, before read noise and quantisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ResponseSpec {
    /// ln X at code 127.5, per channel.
    pub ln_mid: [f64; 3],
    /// Width of the S-curve in ln X (smaller = steeper, shorter toe and shoulder).
    #[serde(deserialize_with = "positive")]
    pub width: f64,
}

/// The bracket: `count` exposures, the shortest first, each the previous one times the next
/// factor of `ratios` (the list repeats when `count` needs more).
///
/// The presets' ratios are unequal on purpose: with every ratio equal (a geometric bracket,
/// "2 stops apart") the data leave a ripple in the recovered response with a period of one
/// exposure step undetermined (Grossberg & Nayar 2003), which only the smoothness term
/// suppresses. Measured on `stripes` at 1280×960 with the replay's defaults, worst error of
/// the recovered response over codes 20..236: 0.90% (4 exposures 2 stops apart from 1/500 s),
/// 0.44% (1/500, 1/160, 1/40, 1/8 s). The presets start at 1/2000 s so that the targets'
/// highlights are seen below the response's shoulder (codes ≥ 245 carry little weight and
/// the smoothness extrapolates them): from 1/500 s marble's highlights merged ~2.5% low and
/// its ρs came out 2.9% off (7 lights, 1280×960); from 1/2000 s, 0.52%.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExposureSpec {
    /// Exposures per light position.
    #[serde(deserialize_with = "positive_usize")]
    pub count: usize,
    /// Shortest exposure, seconds.
    #[serde(deserialize_with = "positive")]
    pub shortest_s: f64,
    /// Factor from each exposure to the next, each > 1, used in turn and repeated.
    pub ratios: Vec<f64>,
}

/// Sensor noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseSpec {
    /// Photo-electrons collected at the exposure of code 127.5 (shot noise: a Gaussian of
    /// variance N electrons); 0 turns shot noise off.
    #[serde(deserialize_with = "non_negative")]
    pub electrons_at_mid: f64,
    /// Read noise, standard deviation in codes, added after the response; 0 turns it off.
    #[serde(deserialize_with = "non_negative")]
    pub read_codes: f64,
}

impl Default for Scene {
    fn default() -> Self {
        Scene::preset(Preset::Stripes)
    }
}

impl Scene {
    /// The built-in scene `p`: 1280×960 (a 1.2 MP lab camera: at 640×480 the 48 px balls
    /// triangulate the light only to ~1% of its distance), 200 mm lens on a 36 mm sensor
    /// (fx ≈ 7111 px), target
    /// r = 40 mm at 1.5 m, three shiny balls r = 20 mm, a 40 mm gray card, 7 light positions
    /// from −60° to +60° on an 800 mm arc, 5 exposures at 1/2000, 1/500, 1/160, 1/40 and 1/8 s.
    pub fn preset(p: Preset) -> Scene {
        let (materials, texture) = match p {
            Preset::Stripes => (
                [
                    // Light wood (maple-ish): warm, low gloss.
                    WardSpec {
                        rho_d: [0.55, 0.38, 0.22],
                        rho_s: [0.05, 0.05, 0.05],
                        beta: 0.22,
                    },
                    // Dark grain: darker, a little glossier.
                    WardSpec {
                        rho_d: [0.24, 0.12, 0.05],
                        rho_s: [0.09, 0.08, 0.07],
                        beta: 0.14,
                    },
                ],
                TextureSpec {
                    kind: TextureKind::Stripes,
                    seed: 1,
                    axis: [0.3, 1.0, 0.2],
                    frequency: 3.0,
                    warp: 0.25,
                    transition: 0.2,
                    shading: 0.35,
                    unshaded: 0.5,
                },
            ),
            Preset::Marble => (
                [
                    // Pale stone, polished.
                    WardSpec {
                        rho_d: [0.78, 0.76, 0.72],
                        rho_s: [0.12, 0.12, 0.12],
                        beta: 0.09,
                    },
                    // Grey-green veins.
                    WardSpec {
                        rho_d: [0.14, 0.2, 0.16],
                        rho_s: [0.08, 0.08, 0.08],
                        beta: 0.12,
                    },
                ],
                TextureSpec {
                    kind: TextureKind::Marble,
                    seed: 2,
                    axis: [1.0, 0.6, 0.3],
                    frequency: 2.0,
                    warp: 0.8,
                    transition: 0.3,
                    shading: 0.3,
                    unshaded: 0.5,
                },
            ),
        };
        // Shiny green paint, as the paper's table-tennis balls.
        let ball = |c: [f64; 3]| BallSpec {
            centre_mm: c,
            radius_mm: 20.0,
            material: WardSpec {
                rho_d: [0.03, 0.12, 0.04],
                rho_s: [0.6, 0.6, 0.6],
                beta: 0.03,
            },
        };
        Scene {
            preset: None,
            seed: 1,
            camera: CameraSpec {
                width: 1280,
                height: 960,
                lens_mm: 200.0,
                sensor_width_mm: 36.0,
                dist: [0.0; 5],
            },
            target: TargetSpec {
                centre_mm: [0.0, 0.0, -1500.0],
                radius_mm: 40.0,
                materials,
                texture,
            },
            balls: vec![
                ball([-100.0, 60.0, -1480.0]),
                ball([100.0, 62.0, -1520.0]),
                ball([-100.0, -62.0, -1450.0]),
            ],
            card: CardSpec {
                centre_mm: [95.0, -65.0, -1420.0],
                normal: [-0.15, 0.2, 0.97],
                up: [0.0, 1.0, 0.0],
                size_mm: 40.0,
                albedo: 0.18,
            },
            light: LightSpec {
                count: 7,
                start_deg: -60.0,
                end_deg: 60.0,
                commanded_deg: None,
                elevation_deg: 20.0,
                radius_mm: 800.0,
                pivot_mm: None,
                // Warm halogen; irradiance ≈ 1 at the target (800² mm²).
                intensity: [640_000.0, 576_000.0, 480_000.0],
                ambient: [0.0; 3],
                background: [0.0; 3],
            },
            response: ResponseSpec {
                ln_mid: [-8.45, -8.5, -8.6],
                width: 0.7,
            },
            exposures: ExposureSpec {
                count: 5,
                shortest_s: 0.0005,
                ratios: vec![4.0, 3.125, 4.0, 5.0],
            },
            noise: NoiseSpec {
                electrons_at_mid: 20_000.0,
                read_codes: 0.5,
            },
        }
    }

    /// `fx = fy` in pixels.
    pub fn focal_px(&self) -> f64 {
        self.camera.lens_mm / self.camera.sensor_width_mm * self.camera.width as f64
    }

    /// The arm angles (degrees), in capture order.
    pub fn commanded_deg(&self) -> Vec<f64> {
        if let Some(v) = &self.light.commanded_deg {
            return v.clone();
        }
        let n = self.light.count;
        if n == 1 {
            return vec![0.5 * (self.light.start_deg + self.light.end_deg)];
        }
        (0..n)
            .map(|k| {
                self.light.start_deg
                    + (self.light.end_deg - self.light.start_deg) * k as f64 / (n - 1) as f64
            })
            .collect()
    }

    /// The exposure times of the bracket, seconds, shortest first.
    pub fn exposure_times(&self) -> Vec<f64> {
        let e = &self.exposures;
        let mut t = e.shortest_s;
        (0..e.count)
            .map(|k| {
                if k > 0 {
                    t *= e.ratios[(k - 1) % e.ratios.len()];
                }
                t
            })
            .collect()
    }

    /// Sets the number of light positions (evenly spaced; drops an explicit list).
    pub fn set_light_count(&mut self, n: usize) {
        self.light.count = n.max(1);
        self.light.commanded_deg = None;
    }

    /// Scales the image (and the focal length with it) to `width`×`height`, keeping the
    /// field of view in x: the quick scenes tests use.
    pub fn with_size(mut self, width: u32, height: u32) -> Scene {
        self.camera.width = width;
        self.camera.height = height;
        self
    }

    /// Checks what the field-level checks cannot (cross-field constraints); the message
    /// names the field.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(v) = &self.light.commanded_deg {
            if v.is_empty() {
                return Err("field `light.commanded_deg`: empty list".into());
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(format!("field `light.commanded_deg[{i}]`: not a number"));
            }
        }
        if self.balls.is_empty() {
            return Err("field `balls`: at least one calibration ball is needed".into());
        }
        let n = self.card.normal;
        let u = self.card.up;
        let c = cross(n, u);
        if dot(c, c) < 1e-12 * dot(n, n) * dot(u, u) {
            return Err("field `card.up`: parallel to `card.normal`".into());
        }
        let pix = self.camera.width as u64 * self.camera.height as u64;
        if pix > 64 * 1024 * 1024 {
            return Err(format!(
                "field `camera.width`/`camera.height`: {}x{} is too large",
                self.camera.width, self.camera.height
            ));
        }
        if let Some(i) = self
            .camera
            .dist
            .iter()
            .position(|d| !d.is_finite() || d.abs() > 10.0)
        {
            return Err(format!(
                "field `camera.dist[{i}]`: must be a number in -10..=10"
            ));
        }
        if self.exposures.count > 16 {
            return Err("field `exposures.count`: at most 16".into());
        }
        if self.exposures.ratios.is_empty() && self.exposures.count > 1 {
            return Err("field `exposures.ratios`: needs at least one factor".into());
        }
        if let Some(i) = self
            .exposures
            .ratios
            .iter()
            .position(|r| !(r.is_finite() && *r > 1.0 && *r <= 1e3))
        {
            return Err(format!(
                "field `exposures.ratios[{i}]`: must be a number in (1, 1000]"
            ));
        }
        Ok(())
    }

    /// Parses a scene file's text; `name` is used in error messages (the file name).
    pub fn from_toml_str(text: &str, name: &str) -> Result<Scene, String> {
        // Pass 1: the file alone, over stripes defaults, for toml's line/column on any
        // unknown field, wrong type or out-of-range value.
        let first: Scene = toml::from_str(text).map_err(|e| format!("{name}: {e}"))?;
        let preset = first.preset.unwrap_or(Preset::Stripes);
        let scene = if preset == Preset::Stripes {
            first
        } else {
            // Pass 2: lay the file's fields over the chosen preset.
            let user: toml::Table = toml::from_str(text).map_err(|e| format!("{name}: {e}"))?;
            let mut base = toml::Table::try_from(Scene::preset(preset))
                .map_err(|e| format!("{name}: internal: {e}"))?;
            merge(&mut base, user);
            toml::Value::Table(base)
                .try_into()
                .map_err(|e| format!("{name}: {e}"))?
        };
        scene.validate().map_err(|e| format!("{name}: {e}"))?;
        Ok(scene)
    }

    /// Reads a scene file.
    pub fn from_toml_file(path: &Path) -> Result<Scene, String> {
        let text = crate::storage::input::read_text(path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Scene::from_toml_str(&text, &path.display().to_string())
    }
}

/// Lays `over` onto `base`: tables merge key by key, anything else replaces.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

impl Default for CameraSpec {
    fn default() -> Self {
        Scene::default().camera
    }
}
impl Default for TargetSpec {
    fn default() -> Self {
        Scene::default().target
    }
}
impl Default for TextureSpec {
    fn default() -> Self {
        Scene::default().target.texture
    }
}
impl Default for CardSpec {
    fn default() -> Self {
        Scene::default().card
    }
}
impl Default for LightSpec {
    fn default() -> Self {
        Scene::default().light
    }
}
impl Default for ResponseSpec {
    fn default() -> Self {
        Scene::default().response
    }
}
impl Default for ExposureSpec {
    fn default() -> Self {
        Scene::default().exposures
    }
}
impl Default for NoiseSpec {
    fn default() -> Self {
        Scene::default().noise
    }
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

// Field checks run inside deserialisation, so toml reports them with the line and column.

fn check<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
    ok: impl Fn(&T) -> bool,
    what: &str,
) -> Result<T, D::Error> {
    let v = T::deserialize(d)?;
    if ok(&v) {
        Ok(v)
    } else {
        Err(serde::de::Error::custom(what))
    }
}

fn positive<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    check(
        d,
        |x: &f64| x.is_finite() && *x > 0.0,
        "must be a number > 0",
    )
}
fn non_negative<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    check(
        d,
        |x: &f64| x.is_finite() && *x >= 0.0,
        "must be a number ≥ 0",
    )
}
fn unit_closed<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    check(d, |x: &f64| (0.0..=1.0).contains(x), "must be in 0..=1")
}
fn unit_open<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    check(
        d,
        |x: &f64| *x > 0.0 && *x < 1.0,
        "must be strictly between 0 and 1",
    )
}
fn positive_u32<'de, D: Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    check(d, |x: &u32| *x > 0, "must be > 0")
}
fn positive_usize<'de, D: Deserializer<'de>>(d: D) -> Result<usize, D::Error> {
    check(d, |x: &usize| *x > 0, "must be > 0")
}
fn albedo3<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    check(
        d,
        |v: &[f64; 3]| v.iter().all(|x| (0.0..=1.0).contains(x)),
        "each channel must be in 0..=1",
    )
}
fn non_negative3<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    check(
        d,
        |v: &[f64; 3]| v.iter().all(|x| x.is_finite() && *x >= 0.0),
        "each channel must be a number ≥ 0",
    )
}
fn nonzero3<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    check(
        d,
        |v: &[f64; 3]| v.iter().all(|x| x.is_finite()) && dot(*v, *v) > 1e-12,
        "must be a non-zero vector",
    )
}
fn in_front<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    check(
        d,
        |v: &[f64; 3]| v.iter().all(|x| x.is_finite()) && v[2] < 0.0,
        "must be a point in front of the camera (z < 0)",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_round_trip_through_toml() {
        for p in [Preset::Stripes, Preset::Marble] {
            let mut s = Scene::preset(p);
            s.preset = Some(p);
            let text = toml::to_string(&s).unwrap();
            assert_eq!(Scene::from_toml_str(&text, "x.toml").unwrap(), s);
        }
    }

    #[test]
    fn a_file_overrides_only_what_it_names() {
        let s = Scene::from_toml_str(
            "preset = \"marble\"\n[light]\ncommanded_deg = [-30.0, 30.0]\n[target.texture]\nwarp = 0.1\n",
            "f.toml",
        )
        .unwrap();
        let m = Scene::preset(Preset::Marble);
        assert_eq!(s.commanded_deg(), vec![-30.0, 30.0]);
        assert_eq!(s.target.texture.warp, 0.1);
        assert_eq!(s.target.texture.kind, TextureKind::Marble);
        assert_eq!(s.target.materials, m.target.materials);
        assert_eq!(s.light.radius_mm, m.light.radius_mm);
    }

    #[test]
    fn errors_name_file_field_and_line() {
        let e = Scene::from_toml_str("[card]\nalbedo = 1.5\n", "card.toml").unwrap_err();
        assert!(
            e.contains("card.toml") && e.contains("albedo") && e.contains("line 2"),
            "{e}"
        );
        let e = Scene::from_toml_str(
            "[card]\nnormal = [0.0, 1.0, 0.0]\nup = [0.0, 2.0, 0.0]\n",
            "c.toml",
        )
        .unwrap_err();
        assert!(e.contains("c.toml") && e.contains("card.up"), "{e}");
    }

    #[test]
    fn default_geometry_matches_the_paper_lens() {
        let s = Scene::preset(Preset::Stripes);
        // 200 mm on a 36 mm wide full-frame sensor, 1280 px across.
        assert!((s.focal_px() - 200.0 / 36.0 * 1280.0).abs() < 1e-9);
        assert_eq!(
            s.commanded_deg(),
            vec![-60.0, -40.0, -20.0, 0.0, 20.0, 40.0, 60.0]
        );
        let want = [0.0005, 0.002, 0.00625, 0.025, 0.125];
        let got = s.exposure_times();
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-15, "{got:?}");
        }
    }

    #[test]
    fn exposure_ratios_repeat_and_are_checked() {
        let mut s = Scene::preset(Preset::Stripes);
        s.exposures.count = 6;
        s.exposures.ratios = vec![2.0, 3.0];
        assert_eq!(s.exposure_times().len(), 6);
        let t = s.exposure_times();
        let r: Vec<f64> = t.windows(2).map(|w| w[1] / w[0]).collect();
        for (got, want) in r.iter().zip([2.0, 3.0, 2.0, 3.0, 2.0]) {
            assert!((got - want).abs() < 1e-12, "{r:?}");
        }
        let e = Scene::from_toml_str("[exposures]\nratios = [4.0, 0.5]\n", "b.toml").unwrap_err();
        assert!(
            e.contains("b.toml") && e.contains("exposures.ratios[1]"),
            "{e}"
        );
        let e = Scene::from_toml_str("[exposures]\nratios = []\n", "b.toml").unwrap_err();
        assert!(e.contains("exposures.ratios"), "{e}");
        assert!(Scene::from_toml_str("[exposures]\ncount = 1\nratios = []\n", "b.toml").is_ok());
    }
}

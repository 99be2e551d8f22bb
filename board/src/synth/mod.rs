//! The virtual rig's world: the synthetic scene (`spherefit synth`'s, see `docs/synth.md`),
//! its renderer, and the camera that shows it, [`SynthCamera`]. With the simulated arm
//! ([`crate::device::VirtualArm`]) it is the whole rig without hardware: `spherefit-rig
//! --camera synth:stripes --arm virtual` (the appliance demo on any desktop, and the
//! fixture for choosing light positions), and `spherefit synth` renders its recordings
//! with the same code.
//!
//! The scene: a pinhole camera with a long lens at the origin looking down −z; a target
//! sphere of two Ward materials mixed by a weight texture (wood stripes or marble veins)
//! with shading; three shiny calibration balls; an 18% Lambertian gray card; a point light
//! on the arm with 1/r² falloff; 8-bit exposures through a non-linear response with shot
//! noise, read noise, quantisation and clipping. Shading uses [`ward`], the renderer's own
//! Ward BRDF, never the core's.
//!
//! The arm geometry ([`light_at`]): arm angle θ (degrees) puts the light on the scene's
//! `[light]` arc, pivot + R·(sin θ cos e, sin e, cos θ cos e); so a virtual rig whose plan
//! is the scene's `light.commanded_deg` lights the scene as `spherefit synth` does, and
//! with its bracket and seed it delivers the same frame bytes.
//!
//! Deterministic: same scene and seed ⇒ the same frame bytes; frame `j` of position `k`
//! draws its noise from its own generator ([`frame_seed`]).
//!
//! Room: imports [`crate::device`] (the traits the camera implements, the light track),
//! [`crate::storage`] (the frame type and header the recording stores) and
//! [`crate::clock`]; only [`crate::app`] imports it.

mod camera;
mod render;
mod scene;
mod texture;
pub mod ward;

pub use camera::{SynthCamera, MAX_EXPOSURE_S};
pub use render::{
    expose, frame_seed, label, light_at, light_truth, render, CardTruth, LightTruth, Outline,
    Pinhole, Rendered, Response, SphereTruth, Stage, Truth, LIT_COS,
};
pub use scene::{
    BallSpec, CameraSpec, CardSpec, ExposureSpec, LightSpec, NoiseSpec, Preset, ResponseSpec,
    Scene, TargetSpec, TextureKind, TextureSpec, WardSpec,
};

use core::fmt;
use std::path::Path;

use crate::device::CameraInfo;
use crate::storage::{CardHint, GeometryHints, Header, Intrinsics};

/// Why the synthetic camera could not be opened or could not deliver.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum SynthError {
    /// The scene could not be used; the scene loader's message names the file, the field
    /// and toml's line/column.
    Scene(String),
    /// An exposure time that is not a positive number of seconds (at most
    /// [`MAX_EXPOSURE_S`]).
    Exposure(f64),
    /// A capture before the first [`crate::device::Camera::begin_position`].
    NoPosition,
    /// No virtual arm carries the scene's light.
    NoArm,
}

impl fmt::Display for SynthError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SynthError::Scene(why) => write!(f, "synthetic scene: {why}"),
            SynthError::Exposure(s) => write!(
                f,
                "synthetic camera: exposure {s} s is not in (0, {}] s",
                MAX_EXPOSURE_S
            ),
            SynthError::NoPosition => write!(
                f,
                "synthetic camera: capture before the first light position began"
            ),
            SynthError::NoArm => write!(
                f,
                "synthetic camera: no virtual arm carries the scene's light (use the virtual arm, --arm virtual)"
            ),
        }
    }
}

impl std::error::Error for SynthError {}

impl Scene {
    /// The scene `name` names: `stripes`, `marble`, or a scene file (TOML, `docs/synth.md`);
    /// validated.
    pub fn named(name: &str) -> Result<Scene, SynthError> {
        let scene = match name {
            "stripes" => Scene::preset(Preset::Stripes),
            "marble" => Scene::preset(Preset::Marble),
            file => {
                let p = Path::new(file);
                if !p.is_file() {
                    return Err(SynthError::Scene(format!(
                        "{file:?}: not `stripes`, `marble` or an existing scene file"
                    )));
                }
                Scene::from_toml_file(p).map_err(SynthError::Scene)?
            }
        };
        scene.validate().map_err(SynthError::Scene)?;
        Ok(scene)
    }
}

/// The recording header of `scene`'s camera with the bracket `exposures_s`: camera
/// `synthetic` 3×8-bit, the exact intrinsics, the geometry hints (target and ball radii,
/// the card's pose and albedo), arm units degrees.
pub fn recording_header(scene: &Scene, exposures_s: Vec<f64>) -> Header {
    let cam = Pinhole::of(scene);
    let c = &scene.card;
    let normal = texture::normalize(c.normal);
    Header {
        camera: camera_info(scene),
        intrinsics: Some(Intrinsics {
            fx: cam.fx,
            fy: cam.fy,
            cx: cam.cx,
            cy: cam.cy,
            dist: cam.dist,
        }),
        geometry: GeometryHints {
            target_radius_mm: Some(scene.target.radius_mm),
            ball_radius_mm: scene.balls.first().map(|b| b.radius_mm),
            card: Some(CardHint {
                center: c.centre_mm,
                normal,
                size: c.size_mm,
                albedo: c.albedo,
            }),
            target_circle: None,
            ball_circles: Vec::new(),
        },
        exposures_s,
        arm_units: "deg".into(),
        plan: None,
    }
}

/// What the synthetic camera of `scene` delivers.
pub fn camera_info(scene: &Scene) -> CameraInfo {
    CameraInfo {
        pixel_format: "synthetic".into(),
        width: scene.camera.width,
        height: scene.camera.height,
        channels: 3,
        bit_depth: 8,
    }
}

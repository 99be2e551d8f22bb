//! The synthetic recordings `spherefit synth` writes (`crate::cmd::synth` is the
//! subcommand): renders a recording with known truth, deterministically.
//!
//! The scene (see `docs/synth.md`): a pinhole camera with a long lens at the origin looking
//! down −z; a target sphere of two Ward materials mixed by a weight texture (wood stripes or
//! marble veins) with shading; three shiny calibration balls; an 18% Lambertian gray card; a
//! point light at N arm positions with 1/r² falloff; a bracket of 8-bit exposures through a
//! non-linear response with shot noise, read noise, quantisation and clipping.
//!
//! Shading uses [`ward`], the renderer's own Ward BRDF, never the core's.
//!
//! The scene and the renderer live in the board crate ([`spherefit_board::synth`]), where
//! the virtual rig's synthetic camera renders with the same code; they are re-exported
//! here. [`render`] builds everything in memory (tests and other stages use it directly);
//! [`write()`] puts it on disk: the recording through the board's
//! [`RecordingWriter`], and the truth in
//! `DIR/truth/`. Same scene and seed ⇒ the same frame bytes.

pub use spherefit_board::synth::ward;
pub use spherefit_board::synth::{
    expose, frame_seed, label, light_at, light_truth, recording_header, render, CardTruth,
    LightTruth, Outline, Pinhole, Rendered, Response, SphereTruth, Stage, Truth, LIT_COS,
};
pub use spherefit_board::synth::{
    BallSpec, CameraSpec, CardSpec, ExposureSpec, LightSpec, NoiseSpec, Preset, ResponseSpec,
    Scene, TargetSpec, TextureKind, TextureSpec, WardSpec,
};

use std::path::Path;

use anyhow::Context;
use serde_json::json;
use spherefit_board::device::{Frame, FrameData};
use spherefit_board::storage::imageio::{self, LdrImage};
use spherefit_board::storage::RecordingWriter;

/// Writes the recording (manifest + frames) into `dir` and the truth into `dir/truth/`.
/// Refuses a directory that already holds a recording.
pub fn write(scene: &Scene, r: &Rendered, dir: &Path) -> anyhow::Result<()> {
    let t = &r.truth;
    let header = recording_header(scene, scene.exposure_times());
    let mut writer = RecordingWriter::create(dir, header)?;
    write_truth(scene, r, &dir.join("truth"))?;

    // A synthetic clock: 2 s per arm move, exposure + 50 ms per frame.
    let (mut sequence, mut clock_us) = (0u64, 0u64);
    for (k, bracket) in r.frames.iter().enumerate() {
        let deg = t.lights[k].commanded_deg;
        clock_us += 2_000_000;
        writer.begin_position(deg)?;
        for (exposure_s, img) in bracket {
            sequence += 1;
            let frame = Frame {
                data: FrameData::Ldr(img.view().context("synthetic frame")?),
                sequence,
                timestamp_us: clock_us,
                exposure_s: *exposure_s,
            };
            writer.write_frame(&frame, *exposure_s)?;
            clock_us += (exposure_s * 1e6) as u64 + 50_000;
        }
        writer.commit_position(deg)?;
    }
    Ok(())
}

/// Writes `material.json`, `weights.exr`, `lights.json`, `response.csv`, `geometry.json`,
/// `labels.png`, `scene.toml` and `hdr/light-NN.exr` into `dir`.
pub fn write_truth(scene: &Scene, r: &Rendered, dir: &Path) -> anyhow::Result<()> {
    let t = &r.truth;
    let (w, h) = (scene.camera.width, scene.camera.height);
    std::fs::create_dir_all(dir.join("hdr")).with_context(|| dir.display().to_string())?;
    let put = |name: &str, text: String| -> anyhow::Result<()> {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| p.display().to_string())
    };
    let pretty = |v: &serde_json::Value| serde_json::to_string_pretty(v).expect("json values");

    let materials: Vec<_> = t
        .materials
        .iter()
        .map(|m| json!({"rho_d": m.rho_d, "rho_s": m.rho_s, "beta": m.beta}))
        .collect();
    put(
        "material.json",
        pretty(&json!({
            "model": "ward-isotropic",
            "materials": materials,
            "weight_convention": "each material's weights scaled so their 99.5th percentile over the target's pixels is 1",
            "weight_scale": t.weight_scale,
        })),
    )?;

    let m0: Vec<f32> = t.weights.iter().map(|g| g[0]).collect();
    let m1: Vec<f32> = t.weights.iter().map(|g| g[1]).collect();
    let valid: Vec<f32> = t
        .labels
        .iter()
        .zip(&t.mixed)
        .map(|(&l, &mixed)| (l == label::TARGET && !mixed) as u8 as f32)
        .collect();
    let lit: Vec<f32> = t.lit.iter().map(|&n| n as f32).collect();
    imageio::write_exr_channels(
        &dir.join("weights.exr"),
        w,
        h,
        &[("m0", &m0), ("m1", &m1), ("valid", &valid), ("lit", &lit)],
    )?;

    let lights: Vec<_> = t
        .lights
        .iter()
        .map(|l| {
            json!({
                "direction": l.direction,
                "position": l.position_mm,
                "distance_mm": l.distance_mm,
                "intensity": l.intensity,
                "commanded": l.commanded_deg,
                "highlights_px": l.highlights_px,
            })
        })
        .collect();
    put(
        "lights.json",
        pretty(&json!({
            "units": "position and distance in mm (camera frame); intensity in radiance x mm^2, irradiance = intensity / r^2 with r in mm",
            "lights": lights,
        })),
    )?;

    let mut csv = String::from("code,ln_exposure_r,ln_exposure_g,ln_exposure_b\n");
    for code in 0..=255u32 {
        let z = code as f64;
        csv.push_str(&format!(
            "{code},{:.9},{:.9},{:.9}\n",
            t.response.ln_exposure(0, z),
            t.response.ln_exposure(1, z),
            t.response.ln_exposure(2, z)
        ));
    }
    put("response.csv", csv)?;

    let sphere = |s: &SphereTruth| {
        json!({
            "centre_mm": s.centre_mm,
            "radius_mm": s.radius_mm,
            "image_circle": {"cx": s.outline.cx, "cy": s.outline.cy, "r": s.outline.r},
            "image_semi_axes_px": s.outline.semi_axes,
            "centre_projection_px": s.centre_projection_px,
        })
    };
    let balls: Vec<_> = t.balls.iter().map(sphere).collect();
    put(
        "geometry.json",
        pretty(&json!({
            "pixel_convention": "pixel (i, j) has its centre at (i + 0.5, j + 0.5); ray (x, -y, -1) with (x, y) = undistort((u-cx)/fx, (v-cy)/fy), OpenCV k1 k2 p1 p2 k3",
            "camera": {
                "width": w, "height": h,
                "fx": t.camera.fx, "fy": t.camera.fy, "cx": t.camera.cx, "cy": t.camera.cy,
                "dist": t.camera.dist,
            },
            "target": sphere(&t.target),
            "balls": balls,
            "card": {
                "centre_mm": t.card.centre_mm,
                "normal": t.card.normal,
                "up": t.card.up,
                "size_mm": t.card.size_mm,
                "albedo": t.card.albedo,
                "corners_mm": t.card.corners_mm,
                "image_quad_px": t.card.quad_px,
            },
            "labels": {"background": label::BACKGROUND, "target": label::TARGET, "card": label::CARD, "ball0": label::BALL0},
            "cast_shadowed_pixels": t.cast_shadowed,
        })),
    )?;

    imageio::write_png(
        &dir.join("labels.png"),
        &LdrImage {
            width: w,
            height: h,
            channels: 1,
            bit_depth: 8,
            data: t.labels.iter().map(|&l| l as u16).collect(),
        },
    )?;
    put(
        "scene.toml",
        toml::to_string(scene).context("serialising the scene")?,
    )?;
    for (k, img) in r.radiance.iter().enumerate() {
        imageio::write_hdr_exr(&dir.join("hdr").join(format!("light-{k:02}.exr")), img)?;
    }
    Ok(())
}

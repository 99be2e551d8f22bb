//! `spherefit lights`: distant-light directions from one mirror ball, orthographic view.
//!
//! The mask marks the ball; a circle is fitted to its sub-pixel boundary. In each image
//! the highlight peak (centroid of the clipped blob when it clips) gives the normal, and the
//! mirror reflection of the view (0, 0, 1) about it gives the light direction (x right,
//! y up, z toward the camera). Output `lights.json`:
//! `{"lights": [{"image", "direction", "position": null, "intensity": null, "highlight"}]}`,
//! in image order, plus the ball circle.
use crate::photometric::{nonzero, read_png, to_hdr};
use anyhow::{anyhow, bail, Context, Result};
use spherefit::geometry::{fit_circle, mask_edge_points, sphere_from_circle, Camera, Circle};
use spherefit::lights::{highlight_peak, light_from_balls, Light};
use std::path::{Path, PathBuf};

/// One calibrated light and where its highlight was.
#[derive(Debug, Clone, Copy)]
pub struct BallLight {
    /// The light (direction only).
    pub light: Light,
    /// Highlight peak, image point (pixels).
    pub highlight: [f64; 2],
}

/// The ball circle from a mask image (non-zero = ball).
pub fn circle_from_mask(mask: &Path) -> Result<(Circle, u32, u32)> {
    let m = read_png(mask)?;
    let inside = nonzero(&m);
    let pts = mask_edge_points(&inside, m.width, m.height);
    let c = fit_circle(&pts).ok_or_else(|| {
        anyhow!(
            "{}: mask has no round region to fit a circle to",
            mask.display()
        )
    })?;
    Ok((c, m.width, m.height))
}

/// Directions of the lights in `images` from the mirror ball marked by `mask`.
pub fn mirror_ball_lights(mask: &Path, images: &[PathBuf]) -> Result<(Circle, Vec<BallLight>)> {
    let (circle, w, h) = circle_from_mask(mask)?;
    let cam = Camera::Orthographic;
    let ball = sphere_from_circle(&cam, &circle, 1.0);
    let mut out = Vec::with_capacity(images.len());
    for (i, path) in images.iter().enumerate() {
        let png = read_png(path)?;
        if (png.width, png.height) != (w, h) {
            bail!(
                "{}: {}x{} but the mask is {w}x{h}",
                path.display(),
                png.width,
                png.height
            );
        }
        let hdr = to_hdr(&png);
        let peak = highlight_peak(&hdr, &circle)
            .map_err(|e| anyhow!("{}: light {i}: {e}", path.display()))?;
        let light = light_from_balls(&cam, &[ball], &[peak])
            .map_err(|e| anyhow!("{}: light {i}: {e}", path.display()))?;
        out.push(BallLight {
            light,
            highlight: peak,
        });
    }
    Ok((circle, out))
}

/// Arguments of `spherefit lights`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// PNG marking the ball (non-zero inside).
    #[arg(long)]
    pub mask: PathBuf,
    /// Output lights.json.
    #[arg(long)]
    pub out: PathBuf,
    /// One image per light, in order.
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
}

/// Runs `spherefit lights`.
pub fn run(args: &Args) -> Result<()> {
    let (mask, out, images) = (&args.mask, &args.out, &args.images);
    if images.is_empty() {
        bail!("no images given");
    }
    let (circle, lights) = mirror_ball_lights(mask, images)?;
    let list: Vec<_> = images
        .iter()
        .zip(&lights)
        .map(|(p, l)| {
            serde_json::json!({
                "image": p.display().to_string(),
                "direction": l.light.direction,
                "position": l.light.position,
                "intensity": l.light.intensity,
                "residual": l.light.residual,
                "highlight": l.highlight,
            })
        })
        .collect();
    let json = serde_json::json!({
        "camera": "orthographic",
        "ball": {"center": [circle.cx, circle.cy], "radius": circle.r},
        "lights": list,
    });
    std::fs::write(out, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("{}: cannot write", out.display()))?;
    Ok(())
}

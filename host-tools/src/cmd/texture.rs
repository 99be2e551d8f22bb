//! `spherefit texture RESULT --out TEX.exr [--size N] [--tile]`: the result's weight map
//! unwrapped into a square UV texture ([`crate::texture`], `docs/texture.md`), plus a
//! `TEX.png` preview coloured like `weights.png` (unobserved texels magenta).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use crate::result::CaptureResult;
use crate::texture::{Texture, DEFAULT_SIZE};

/// Arguments of `spherefit texture`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A result directory (material.json, weights.exr, scene.json, as replay/fit write them).
    pub result: PathBuf,
    /// The texture to write (EXR, channels m0..m{K-1} and valid); TEX.png beside it.
    #[arg(long, value_name = "TEX.exr")]
    pub out: PathBuf,
    /// Texture side in texels (even, 2..8192).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_SIZE)]
    pub size: u32,
    /// Make the texture tile seamlessly (cross-fades a band of 1/8 of the side at each edge
    /// with the opposite half; for objects larger than the captured patch).
    #[arg(long)]
    pub tile: bool,
}

/// Runs `spherefit texture`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let png = check_output(&args.out, &args.result)?;
    let result = CaptureResult::open(&args.result)?;
    let (tex, cov) = Texture::unwrap(&result.weights, &result.geometry, args.size)
        .with_context(|| format!("{}: unwrapping the weight map", args.result.display()))?;
    let tex = if args.tile { tex.tiled() } else { tex };
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    tex.write_exr(&args.out)?;
    tex.write_preview_png(&png)?;
    println!(
        "texture={} size={} materials={} tile={} valid_texels={:.4} fitted_pixels_on_face={:.4} fitted_area_on_face={:.4}",
        args.out.display(),
        tex.size(),
        tex.materials(),
        tex.is_tiled(),
        tex.valid_fraction(),
        cov.pixels_on_face as f64 / cov.valid_pixels.max(1) as f64,
        cov.area_fraction,
    );
    Ok(())
}

/// The preview's path for an output `X.exr` (`X.png`), after refusing an output that is a
/// directory, is not `.exr`, or lies inside the result it is made from.
pub fn check_output(out: &Path, result: &Path) -> anyhow::Result<PathBuf> {
    if out.is_dir() {
        bail!(
            "{}: is a directory; --out names the EXR file to write",
            out.display()
        );
    }
    if out.extension().and_then(|e| e.to_str()) != Some("exr") {
        bail!("{}: --out must name an .exr file", out.display());
    }
    if let (Ok(o), Ok(r)) = (
        out.parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
            .canonicalize(),
        result.canonicalize(),
    ) {
        if o.starts_with(&r) && r.join("weights.exr") == o.join(out.file_name().unwrap_or_default())
        {
            bail!(
                "{}: would overwrite the result's own weight map",
                out.display()
            );
        }
    }
    Ok(out.with_extension("png"))
}

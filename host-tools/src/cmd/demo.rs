//! `spherefit demo`: synthesise a scene, replay it, compare with the truth, render Fig. 3 and
//! write the HTML report (the steps are `spherefit synth`, `spherefit replay`, `spherefit
//! report --truth`, `spherefit render --mesh` and `spherefit report --html`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use crate::cmd::{render, replay, synth};
use crate::shade::{self, Rendered};

/// Arguments of `spherefit demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Working directory: the recording goes to OUT/recording, the results to OUT/result,
    /// the HTML report to OUT/report.html (and OUT/report_files/).
    /// Must be empty, missing, or a previous demo's directory (which is then replaced).
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Scene: `stripes`, `marble` or a scene file.
    #[arg(long, default_value = "stripes")]
    pub scene: String,
    /// Light positions.
    #[arg(long)]
    pub lights: Option<usize>,
}

const MARKER: &str = ".spherefit-demo";

/// Clears a previous demo's directory; refuses anything else that is not empty.
fn prepare(out: &Path) -> anyhow::Result<()> {
    if out.exists() {
        let empty = std::fs::read_dir(out)
            .with_context(|| format!("{}", out.display()))?
            .next()
            .is_none();
        if !empty {
            if !out.join(MARKER).exists() {
                bail!(
                    "{}: exists, is not empty and was not made by `spherefit demo`; \
                     choose another --out (nothing was changed)",
                    out.display()
                );
            }
            for sub in ["recording", "result", "report_files"] {
                let p = out.join(sub);
                if p.exists() {
                    std::fs::remove_dir_all(&p).with_context(|| format!("{}", p.display()))?;
                }
            }
            let page = out.join("report.html");
            if page.exists() {
                std::fs::remove_file(&page).with_context(|| format!("{}", page.display()))?;
            }
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
    std::fs::write(out.join(MARKER), "made by spherefit demo; safe to delete\n")
        .with_context(|| format!("{}", out.display()))?;
    Ok(())
}

/// Runs `spherefit demo`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    prepare(&args.out)?;
    let recording = args.out.join("recording");
    let result = args.out.join("result");
    synth::run(&synth::Args {
        scene: args.scene.clone(),
        out: recording.clone(),
        lights: args.lights,
        seed: None,
        exposures: None,
    })?;
    replay::run(&replay::Args {
        recording: recording.clone(),
        out: result.clone(),
        response: "auto".into(),
        lambda: spherefit_board::session::DEFAULT_LAMBDA,
        calib: None,
        materials: crate::cmd::fit::MaterialsArg::Auto,
    })?;
    let cmp = crate::report::compare(&recording.join("truth"), &result)?;
    println!("\nrecovered vs truth ({}):\n{cmp}", args.scene);
    let fig3 = fig3(&result)?;
    println!(
        "Fig. 3, the recovered texture on a teapot and a torus under two lights that were not captured: {}",
        fig3.display()
    );
    let page = crate::report::page::write(
        &result,
        Some(&recording.join("truth")),
        &args.out.join("report.html"),
    )?;
    println!("the report, to open in a browser: {}", page.html.display());
    println!("outputs in {}", result.display());
    Ok(())
}

/// The two novel lights of the demo's Fig. 3, in the scene frame (mm from the captured
/// sphere's centre): upper left in front, and low on the right.
pub const FIG3_LIGHTS: [&str; 2] = ["-350,300,500", "450,120,250"];

/// The demo's Fig. 3 viewpoint (scene frame, mm): the capture camera's distance, 19° above.
pub const FIG3_EYE: &str = "0,490,1418";

/// The meshes of Fig. 3, in the order of its rows.
pub const FIG3_MESHES: [&str; 2] = ["teapot", "torus"];

/// The paper's Fig. 3 for a result: the teapot and the torus ([`FIG3_MESHES`]), each under
/// each of [`FIG3_LIGHTS`], seen from [`FIG3_EYE`] with the capture camera's field of view,
/// the texture tiled, at `size` (`WxH`; default the capture's). Returns `{mesh}-{a,b}` and
/// the image, in the order teapot a, teapot b, torus a, torus b.
pub fn fig3_images(result: &Path, size: Option<&str>) -> anyhow::Result<Vec<(String, Rendered)>> {
    let mut out = Vec::new();
    for mesh in FIG3_MESHES {
        for (light, tag) in FIG3_LIGHTS.iter().zip(["a", "b"]) {
            let name = format!("{mesh}-{tag}");
            let mut a = render::Args::new(result, Path::new(&format!("{name}.exr")));
            a.scene.mesh = Some(mesh.into());
            a.scene.light = vec![light.to_string()];
            // The texture tiled (the built-ins' UVs wrap), seen from a little above.
            a.scene.tile = true;
            a.scene.eye = Some(FIG3_EYE.into());
            a.scene.size = size.map(str::to_string);
            let mut img = render::render_images(&a)?;
            out.push((name, img.remove(0)));
        }
    }
    Ok(out)
}

/// Renders [`fig3_images`] at the capture's size into `RESULT/fig3/` as `{mesh}-{a,b}.exr/.png`
/// (one exposure), and all four in `fig3.png` (rows: teapot, torus; columns: light a, b).
/// Returns the path of `fig3.png`.
pub fn fig3(result: &Path) -> anyhow::Result<PathBuf> {
    let dir = result.join("fig3");
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let (names, images): (Vec<String>, Vec<Rendered>) =
        fig3_images(result, None)?.into_iter().unzip();
    let exposure = shade::exposure(&images);
    for (img, name) in images.iter().zip(&names) {
        let exr = dir.join(format!("{name}.exr"));
        shade::write_exr(&exr, img)?;
        shade::write_png(&exr.with_extension("png"), img, exposure)?;
    }
    let path = dir.join("fig3.png");
    shade::write_montage(&path, &images, 2, exposure)?;
    Ok(path)
}

//! `spherefit report RESULT [--truth DIR/truth] [--html FILE.html]`: with `--html`, the
//! page a person opens in a browser ([`crate::report::page`], `docs/report.md`); with
//! `--truth`, the recovered parameters against a synthetic recording's truth
//! ([`crate::report::compare`]), printed (and, with `--html`, on the page too).

use std::path::PathBuf;

use anyhow::bail;

/// Arguments of `spherefit report`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A result directory (what `spherefit replay`, `fit` or the rig wrote).
    pub out: PathBuf,
    /// The truth directory of the synthetic recording that was replayed (DIR/truth).
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Write the HTML report here; its pictures and charts go to FILE_files/ beside it.
    #[arg(long, value_name = "FILE.html")]
    pub html: Option<PathBuf>,
}

/// Runs `spherefit report`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let Some(html) = &args.html else {
        let Some(truth) = &args.truth else {
            bail!("nothing to report: give --html FILE.html (the page), --truth DIR/truth (the comparison), or both");
        };
        let cmp = crate::report::compare(truth, &args.out)?;
        print!("{cmp}");
        return Ok(());
    };
    let w = crate::report::page::write(&args.out, args.truth.as_deref(), html)?;
    if let Some(cmp) = &w.comparison {
        print!("{cmp}");
    }
    println!(
        "report={} files={} pictures={} charts={} fig3={}",
        w.html.display(),
        w.files.display(),
        w.pictures,
        w.charts,
        w.fig3
    );
    Ok(())
}

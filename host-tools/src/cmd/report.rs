//! `spherefit report OUT --truth DIR/truth`: compares any replay's outputs with the truth of
//! the synthetic recording that was replayed ([`crate::report::compare`]) and prints it.

use std::path::PathBuf;

/// Arguments of `spherefit report`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A replay's output directory.
    pub out: PathBuf,
    /// The truth directory of the synthetic recording that was replayed (DIR/truth).
    #[arg(long)]
    pub truth: PathBuf,
}

/// Runs `spherefit report`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let cmp = crate::report::compare(&args.truth, &args.out)?;
    print!("{cmp}");
    Ok(())
}

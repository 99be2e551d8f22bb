//! `spherefit report`: what a result holds, for a person. [`compare`] measures a replay of
//! a synthetic recording against its truth (the text the command prints); [`page`] writes
//! the HTML report (`docs/report.md`): the paper's Fig. 2, every light's source, restored
//! sphere and residual, the fit's convergence and held-out errors, the lights around the
//! sphere, Fig. 3 and, with a truth, the recovered against the true parameters.

mod compare;
mod images;
pub mod page;
mod plots;

pub use compare::{compare, Comparison, LightMatch, MaterialMatch, Params, MIN_COVERAGE};

//! K from the data (`--materials auto`): the number of materials chosen by held-out-light
//! error, measured on the same fit procedure that is delivered.
//!
//! For each candidate K in `1..=max_materials` the stored lights are split into
//! [`SelectOptions::folds`] folds by index (`l mod folds`); for each fold a fitter with the
//! same configuration (only K changed) is fitted in one batch ([`Fitter::refit`], exactly
//! what the caller then runs on all lights) on the other folds' lights and scored on the
//! fold's own lights. A K's score is the pooled relative RMSE `sqrt(Σ(pred − obs)² /
//! Σ obs²)` over every held-out sample of every fold (each light is held out once).
//!
//! A K is *feasible* when every fold's fit keeps every material inside the energy bound
//! ([`SelectOptions::energy_max`]: `ρd_c + ρs_c ≤ energy_max` per channel, in the units of
//! the light intensities under the scale convention, where a pure material's weight is 1):
//! a lobe with ρs ≈ 1e7 is not a material, whatever its held-out score. In gray-card units
//! ρd and ρs are albedos, and the diffuse albedo plus the Ward lobe's hemispherical albedo
//! (≈ ρs for small β) cannot exceed 1: the default bound is 1.
//!
//! Choice: start from K = 1; a larger feasible K replaces the current choice only if its
//! score is below `(1 − margin)` × the current choice's score ([`SelectOptions::margin`]),
//! so the smaller K wins ties and near-ties (multi-material fits of a one-material object
//! fit noise in the kept lights). A K's remaining folds are skipped once one fold breaks
//! the energy bound (it cannot become feasible), and with [`SelectOptions::greedy`] the
//! sweep stops at the first K that does not replace the current choice (forward
//! selection: larger K are not tried; [`MaterialScore::tried`] says which were).

use super::{Estimate, FitConfig, FitError, Fitter, ResidualSums, MAX_MATERIALS};
use alloc::vec::Vec;

/// How [`Fitter::select_materials`] chooses K.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelectOptions {
    /// Largest K tried (1..=[`MAX_MATERIALS`]).
    pub max_materials: usize,
    /// Number of held-out folds (lights `l` with `l mod folds == f` form fold `f`); at
    /// least 2, and at most the number of lights.
    pub folds: usize,
    /// A larger K must lower the held-out score by more than this fraction.
    pub margin: f64,
    /// Stop the sweep at the first K that does not replace the current choice.
    pub greedy: bool,
    /// Energy bound: a K is feasible only if every fold's materials have
    /// `ρd_c + ρs_c ≤ energy_max` in every channel (module doc); `f64::INFINITY` when the
    /// units are relative (no gray card, unknown light intensities).
    pub energy_max: f64,
}

impl SelectOptions {
    /// K in 1..=4, 3 folds, a 5 % margin, greedy, energy bound 1 (gray-card units).
    pub const DEFAULT: SelectOptions = SelectOptions {
        max_materials: 4,
        folds: 3,
        margin: 0.05,
        greedy: true,
        energy_max: 1.0,
    };
}

impl Default for SelectOptions {
    fn default() -> Self {
        SelectOptions::DEFAULT
    }
}

/// One candidate K's figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaterialScore {
    /// K.
    pub materials: usize,
    /// Whether this K was fitted at all (see [`SelectOptions::greedy`]).
    pub tried: bool,
    /// Folds fitted (fewer than [`SelectOptions::folds`] when one broke the energy bound).
    pub folds_fitted: usize,
    /// Pooled held-out relative RMSE over the folds fitted (`None`: not tried, or nothing
    /// to compare).
    pub holdout_relative_rmse: Option<f64>,
    /// Largest `ρd_c + ρs_c` of any material, channel and fold fit.
    pub max_energy: f64,
    /// Every fold's materials inside [`SelectOptions::energy_max`].
    pub feasible: bool,
}

/// The outcome of [`Fitter::select_materials`].
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    /// The chosen K.
    pub chosen: usize,
    /// Every candidate's figures, K = 1 first.
    pub scores: Vec<MaterialScore>,
    /// The options used.
    pub options: SelectOptions,
}

/// Largest `ρd_c + ρs_c` over the materials and channels.
pub fn max_energy(e: &Estimate) -> f64 {
    e.materials
        .iter()
        .flat_map(|m| (0..3).map(move |c| m.rho_d[c] + m.rho_s[c]))
        .fold(
            0.0f64,
            |a, b| if b.is_nan() { f64::INFINITY } else { a.max(b) },
        )
}

impl Selection {
    /// The rule of the module doc applied to `scores`.
    fn choose(scores: &[MaterialScore], margin: f64) -> usize {
        let mut best: Option<(usize, f64)> = None;
        for s in scores {
            let (true, Some(h)) = (s.feasible, s.holdout_relative_rmse) else {
                continue;
            };
            match best {
                None => best = Some((s.materials, h)),
                Some((_, bh)) if h < (1.0 - margin) * bh => best = Some((s.materials, h)),
                _ => {}
            }
        }
        best.map_or(1, |b| b.0)
    }
}

impl Fitter {
    /// A fitter with the same configuration except `config`, the same points, and the
    /// stored lights for which `keep(l)` holds; no estimate.
    fn subset(&self, config: FitConfig, keep: &dyn Fn(usize) -> bool) -> Fitter {
        let n = self.points.len();
        let mut f = Fitter {
            config,
            points: self.points.clone(),
            lights: Vec::new(),
            obs: Vec::new(),
            valid: Vec::new(),
            estimate: None,
            start: None,
        };
        for (l, light) in self.lights.iter().enumerate() {
            if keep(l) {
                f.lights.push(*light);
                f.obs.extend_from_slice(&self.obs[l * n..(l + 1) * n]);
                f.valid.extend_from_slice(&self.valid[l * n..(l + 1) * n]);
            }
        }
        f
    }

    /// Chooses K by held-out-light error over the stored lights (module doc). Does not
    /// change this fitter; the caller then fits with the chosen K
    /// ([`Fitter::with_materials`], [`Fitter::refit`]). Errors: fewer lights than folds,
    /// bad options, or a fit error of a fold (e.g. a fold without usable samples).
    pub fn select_materials(&self, opts: &SelectOptions) -> Result<Selection, FitError> {
        let nl = self.lights.len();
        if opts.max_materials == 0
            || opts.max_materials > MAX_MATERIALS
            || opts.folds < 2
            || !(0.0..1.0).contains(&opts.margin)
            || opts.energy_max.is_nan()
        {
            return Err(FitError::BadConfig);
        }
        if nl < opts.folds {
            return Err(FitError::NoUsableSamples);
        }
        let mut scores = Vec::with_capacity(opts.max_materials);
        let mut best: Option<f64> = None;
        let mut stopped = false;
        for k in 1..=opts.max_materials {
            if stopped {
                scores.push(MaterialScore {
                    materials: k,
                    tried: false,
                    folds_fitted: 0,
                    holdout_relative_rmse: None,
                    max_energy: 0.0,
                    feasible: false,
                });
                continue;
            }
            let config = FitConfig {
                materials: k,
                ..self.config
            };
            let mut sums = ResidualSums::default();
            let mut worst = 0.0f64;
            let mut folds_fitted = 0;
            for fold in 0..opts.folds {
                let mut f = self.subset(config, &|l| l % opts.folds != fold);
                f.refit()?;
                folds_fitted += 1;
                worst = worst.max(max_energy(f.estimate().expect("just fitted")));
                for l in (fold..nl).step_by(opts.folds) {
                    let (o, v) = self.observations(l);
                    sums.add(&f.residual_sums(&self.lights[l], o, v));
                }
                if worst > opts.energy_max {
                    break;
                }
            }
            let score = MaterialScore {
                materials: k,
                tried: true,
                folds_fitted,
                holdout_relative_rmse: sums.relative_rmse(),
                max_energy: worst,
                feasible: worst <= opts.energy_max,
            };
            let improves = match (score.feasible, score.holdout_relative_rmse, best) {
                (true, Some(h), None) => Some(h),
                (true, Some(h), Some(b)) if h < (1.0 - opts.margin) * b => Some(h),
                _ => None,
            };
            match improves {
                Some(h) => best = Some(h),
                None => stopped = opts.greedy,
            }
            scores.push(score);
        }
        Ok(Selection {
            chosen: Selection::choose(&scores, opts.margin),
            scores,
            options: *opts,
        })
    }

    /// The same points and stored lights with K materials; no estimate.
    pub fn with_materials(&self, k: usize) -> Result<Fitter, FitError> {
        if k == 0 || k > MAX_MATERIALS {
            return Err(FitError::BadConfig);
        }
        Ok(self.subset(
            FitConfig {
                materials: k,
                ..self.config
            },
            &|_| true,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn score(k: usize, h: f64, feasible: bool) -> MaterialScore {
        MaterialScore {
            materials: k,
            tried: true,
            folds_fitted: 3,
            holdout_relative_rmse: Some(h),
            max_energy: 0.5,
            feasible,
        }
    }

    #[test]
    fn smaller_k_wins_unless_clearly_beaten() {
        // K = 2 only 3 % better than K = 1: K = 1 stays.
        let s = [score(1, 0.10, true), score(2, 0.097, true)];
        assert_eq!(Selection::choose(&s, 0.05), 1);
        // K = 2 30 % better, K = 3 2 % better than K = 2: K = 2.
        let s = [
            score(1, 0.10, true),
            score(2, 0.07, true),
            score(3, 0.0686, true),
        ];
        assert_eq!(Selection::choose(&s, 0.05), 2);
        // An infeasible K never wins, however good its score.
        let s = [score(1, 0.10, true), score(2, 0.01, false)];
        assert_eq!(Selection::choose(&s, 0.05), 1);
    }
}

//! The adaptive plan (`[session] plan = "adaptive"`, `header.plan` of a recording): after
//! the opening positions, each next position is the candidate the fit predicts to lower the
//! largest relative σ of the BRDF parameters most, and the session stops once every ρ and β
//! has relative σ ≤ the target, or after `max_positions`.
//!
//! Per decision, before position `k` (the fit holding positions `0..k`):
//! 1. the estimate's covariance (`Fitter::covariance`, per-sample noise: the σ's
//!    `material.json` reports); every ρ and β at relative σ ≤ `target_rel_sigma` stops;
//! 2. the light's path along the arm (`spherefit::geometry::LightPath`) fitted through the
//!    calibrated light positions at the commanded coordinates so far, which places every
//!    candidate coordinate's light, at the mean intensity measured so far;
//! 3. `Fitter::design` predicts, for each candidate not yet visited, the relative σ's after
//!    adding it: the rows the estimate predicts there (highlights where the estimate puts
//!    them; samples the bracket would clip or lose in the dark left out, from the response
//!    and the shortest and longest exposures);
//! 4. the candidate with the smallest predicted largest relative σ is chosen (the first of
//!    equals, in the order of `candidates`). Without a covariance or a path (too few
//!    calibrated lights), the candidate farthest from every position so far.
//!
//! Every step is deterministic (the fit's blocks sum in a fixed order), so replaying the
//! recording through the same plan makes the same choices, which its replay devices check:
//! they serve only the position recorded at each index.

// Comparisons are written `!(x > y)` on purpose: a NaN must fail them.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use serde_json::json;

use super::{Pipeline, SessionError};
use crate::session::{Event, Observer};
use crate::storage::Choice;
use spherefit::fit::{worst, NoiseModel, SampleRange};
use spherefit::geometry::{LightPath, LightSource};
use spherefit::lights::Light;

/// One position of an adaptive plan, as `plan.json` lists it.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Position index.
    pub k: usize,
    /// The arm position chosen.
    pub position: f64,
    /// Why (as the recording notes it).
    pub choice: Choice,
    /// The candidates scored for it (empty for an opening position or a fallback).
    pub candidates: Vec<Scored>,
}

/// One candidate as a decision scored it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    /// Arm position.
    pub position: f64,
    /// The largest relative σ predicted after adding it.
    pub predicted_rel_sigma: f64,
    /// Points of the BRDF subset it would give a sample.
    pub samples: usize,
    /// Points it would light whose radiance the bracket would clip or lose in the dark.
    pub out_of_range: usize,
}

/// Least cosine between the gray card's normal and a candidate light.
const CARD_COS_MIN: f64 = 0.15;
/// Least cosine between a ball's highlight normal and the view: a highlight nearer the limb
/// is not searched for.
const HIGHLIGHT_COS_MIN: f64 = 0.3;
/// The gray card's predicted radiance must stay measurable when this factor off.
const CARD_MARGIN: f64 = 2.0;

const PARAM_NAMES: [&str; 7] = [
    "rho_d r", "rho_d g", "rho_d b", "rho_s r", "rho_s g", "rho_s b", "beta",
];

/// `material M rho_s g` for parameter `j` of the 7K.
fn param_name(j: usize) -> String {
    format!("material {} {}", j / 7, PARAM_NAMES[j % 7])
}

impl Pipeline {
    /// The position to capture as position `k` and, for an adaptive plan, why; `None` when
    /// an adaptive plan stops before `k` (the reason kept for `plan.json` and shown).
    pub(super) fn next_position(
        &mut self,
        k: usize,
        observer: &mut dyn Observer,
    ) -> Result<Option<(f64, Option<Choice>)>, SessionError> {
        let Some(plan) = self.plan.adaptive.clone() else {
            return Ok(Some((self.plan.positions[k], None)));
        };
        if k < plan.opening.len() {
            let choice = Choice {
                reason: "opening".into(),
                worst_rel_sigma: None,
                worst_parameter: None,
                predicted_rel_sigma: None,
            };
            return Ok(Some(self.decided(
                k,
                plan.opening[k],
                choice,
                Vec::new(),
                observer,
            )));
        }
        if k >= plan.max_positions {
            return Ok(None);
        }
        let Some((fitter, _)) = &self.fitter else {
            self.stop(
                format!("no estimate after {k} positions (the layout was not found): nothing to plan from"),
                observer,
            );
            return Ok(None);
        };
        fitter
            .estimate()
            .ok_or(SessionError::Internal("a fit without an estimate"))?;
        let cov = fitter.covariance(NoiseModel::PerSample);
        let rel_now = cov.as_ref().map(|c| {
            let e = fitter.estimate().expect("checked above");
            relative_sigma(c, e)
        });
        let now = rel_now.as_deref().map(worst);
        self.sigmas = rel_now.as_deref().map(describe_groups);
        if let Some((w, j)) = now {
            if w <= plan.target_rel_sigma {
                self.stop(
                    format!(
                        "target reached after {k} positions: every rho and beta at relative sigma <= {} (largest {:.4}, {})",
                        plan.target_rel_sigma,
                        w,
                        param_name(j)
                    ),
                    observer,
                );
                return Ok(None);
            }
        }
        let left: Vec<f64> = plan
            .candidates
            .iter()
            .copied()
            .filter(|c| !self.commanded.contains(c))
            .collect();
        if left.is_empty() {
            self.stop(
                format!("every candidate visited after {k} positions"),
                observer,
            );
            return Ok(None);
        }
        let range = self.sample_range();
        let path = self.light_path();
        // Candidates where the light could not be calibrated (the gray card or a ball's
        // highlight unmeasurable) are never chosen: the session would fail there.
        let left: Vec<f64> = match &path {
            Some(path) => left
                .into_iter()
                .filter(|&c| self.calibratable(&self.predicted_light(path, c), &range))
                .collect(),
            None => left,
        };
        if left.is_empty() {
            self.stop(
                format!("no candidate left where the light can be calibrated after {k} positions"),
                observer,
            );
            return Ok(None);
        }
        let scored = match (&cov, &path) {
            (Some(cov), Some(path)) => {
                let sources: Vec<LightSource> = left
                    .iter()
                    .map(|&c| self.predicted_light(path, c))
                    .collect();
                fitter.design(cov, &sources, range).map(|d| {
                    left.iter()
                        .zip(&d.candidates)
                        .map(|(&position, c)| Scored {
                            position,
                            predicted_rel_sigma: c.worst().0,
                            samples: c.samples,
                            out_of_range: c.out_of_range,
                        })
                        .collect::<Vec<_>>()
                })
            }
            _ => None,
        };
        let (worst_now, worst_param) = match now {
            Some((w, j)) => (Some(w), Some(param_name(j))),
            None => (None, None),
        };
        let best = scored.as_ref().and_then(|s| {
            s.iter()
                .filter(|c| c.predicted_rel_sigma.is_finite() && c.samples > 0)
                .fold(None::<Scored>, |b, c| match b {
                    Some(b) if !(c.predicted_rel_sigma < b.predicted_rel_sigma) => Some(b),
                    _ => Some(*c),
                })
        });
        let (position, choice) = match best {
            Some(b) => (
                b.position,
                Choice {
                    reason: "predicted".into(),
                    worst_rel_sigma: worst_now,
                    worst_parameter: worst_param,
                    predicted_rel_sigma: Some(b.predicted_rel_sigma),
                },
            ),
            None => (
                self.farthest(&left),
                Choice {
                    reason: "farthest".into(),
                    worst_rel_sigma: worst_now,
                    worst_parameter: worst_param,
                    predicted_rel_sigma: None,
                },
            ),
        };
        Ok(Some(self.decided(
            k,
            position,
            choice,
            scored.unwrap_or_default(),
            observer,
        )))
    }

    /// Keeps the decision for `plan.json` and tells the observer why.
    fn decided(
        &mut self,
        k: usize,
        position: f64,
        choice: Choice,
        candidates: Vec<Scored>,
        observer: &mut dyn Observer,
    ) -> (f64, Option<Choice>) {
        let mut text = format!("position {k} at {position}: {}", choice.reason);
        if let (Some(w), Some(p)) = (choice.worst_rel_sigma, &choice.worst_parameter) {
            text += &format!("; largest relative sigma now {w:.4} ({p})");
            if let Some(g) = self.sigmas.take() {
                text += &format!(" [{g}]");
            }
        }
        if let Some(p) = choice.predicted_rel_sigma {
            text += &format!(
                ", predicted {p:.4} after it (best of {} candidates)",
                candidates.len()
            );
        }
        observer.event(&Event::Plan(&text));
        self.decisions.push(Decision {
            k,
            position,
            choice: choice.clone(),
            candidates,
        });
        (position, Some(choice))
    }

    fn stop(&mut self, reason: String, observer: &mut dyn Observer) {
        observer.event(&Event::Plan(&format!("stop: {reason}")));
        self.stopped = Some(reason);
    }

    /// Ends the session after the positions processed so far, when the source holds no
    /// more (replay of a recording: a fixed plan's positions are the recording's, an
    /// adaptive plan's are chosen again): an adaptive plan that would stop here stops as it
    /// would; one that would go on is stopped with `reason`, noting where it would have
    /// gone. Then what the last position gets (the final layout, `--materials auto`) and
    /// the outputs, unless the plan already ended.
    pub fn close(
        &mut self,
        reason: &str,
        observer: &mut dyn Observer,
    ) -> Result<super::Outcome, SessionError> {
        if !self.finished {
            let k = self.processed();
            if self.stopped.is_none() && k < self.plan.planned() {
                if let Some((next, _)) = self.next_position(k, observer)? {
                    if self.plan.adaptive.is_some() {
                        self.decisions.pop();
                    }
                    self.stop(
                        format!("{reason} after {k} positions (the plan would go on at {next})"),
                        observer,
                    );
                }
            }
            return self.finish(observer);
        }
        Ok(if self.fitter.is_some() {
            super::Outcome::Completed
        } else {
            super::Outcome::NoMaterial
        })
    }

    /// After an adaptive plan stopped before `max_positions`: the last position processed
    /// gets what the last position of a fixed plan gets: `--materials auto`'s choice and
    /// the batch fit with it (`fit_light` already rebuilt on any move of the layout, as
    /// adaptive plans always do), its entry in `fit-history.json` updated.
    pub(super) fn finish_early(&mut self, observer: &mut dyn Observer) -> Result<(), SessionError> {
        let Some(k) = self.processed().checked_sub(1) else {
            return Ok(());
        };
        if !self.select_materials(k)? {
            return Ok(());
        }
        let n = self.plan.planned();
        if let Some(e) = self.estimate().cloned() {
            observer.event(&Event::Fit {
                k,
                n,
                objective: e.objective,
                iterations: e.iterations,
            });
            if let Some(last) = self.history.last_mut().filter(|h| h.light == k) {
                last.kind = crate::storage::FitUpdateKind::Batch;
                last.lights = e.lights;
                last.objective = Some(e.objective);
                last.iterations = e.iterations;
                last.convergence = e.convergence.clone();
            }
        }
        Ok(())
    }

    /// The light's path through the calibrated lights at their commanded coordinates
    /// (positions where the balls triangulated them, else directions).
    fn light_path(&self) -> Option<LightPath> {
        let lights = &self.lights;
        if lights.len() != self.commanded.len() {
            return None;
        }
        let point = |l: &Light| l.position.unwrap_or(l.direction);
        let near = lights.iter().all(|l| l.position.is_some());
        let samples: Vec<(f64, [f64; 3])> = self
            .commanded
            .iter()
            .zip(lights)
            .filter(|(_, l)| near || l.position.is_none())
            .map(|(&c, l)| (c, point(l)))
            .collect();
        LightPath::fit(&samples)
    }

    /// The light a candidate coordinate would give: on the path, at the mean intensity.
    fn predicted_light(&self, path: &LightPath, coordinate: f64) -> LightSource {
        let known: Vec<[f64; 3]> = self.lights.iter().filter_map(|l| l.intensity).collect();
        let intensity = (!known.is_empty()).then(|| {
            let mut s = [0.0; 3];
            for i in &known {
                for c in 0..3 {
                    s[c] += i[c] / known.len() as f64;
                }
            }
            s
        });
        let p = path.at(coordinate);
        let near = self.lights.iter().all(|l| l.position.is_some());
        let light = if near {
            Light {
                direction: p,
                position: Some(p),
                intensity,
                residual: None,
            }
        } else {
            let d = spherefit::linalg::normalize(p);
            Light {
                direction: d,
                position: None,
                intensity,
                residual: None,
            }
        };
        light.source()
    }

    /// Whether a light at `source` could be calibrated: every ball's highlight away from
    /// its limb (the half vector at least [`HIGHLIGHT_COS_MIN`] toward the camera), and the
    /// gray card, where the layout has one, lit at least at [`CARD_COS_MIN`] with a
    /// radiance the bracket measures with a factor [`CARD_MARGIN`] to spare at both ends.
    fn calibratable(&self, source: &LightSource, range: &SampleRange) -> bool {
        use spherefit::linalg::{add, dot, normalize, scale};
        let Some(layout) = &self.layout else {
            return true;
        };
        let toward = |p: [f64; 3]| normalize(scale(p, -1.0));
        for ball in &layout.balls {
            let v = match layout.camera {
                spherefit::geometry::Camera::Orthographic => [0.0, 0.0, 1.0],
                _ => toward(ball.center),
            };
            let h = normalize(add(source.toward(ball.center), v));
            if !(dot(h, v) >= HIGHLIGHT_COS_MIN) {
                return false;
            }
        }
        let Some(card) = &layout.card else {
            return true;
        };
        let l = source.toward(card.center);
        let cos = dot(card.normal, l);
        if !(cos >= CARD_COS_MIN) {
            return false;
        }
        let irradiance = match *source {
            LightSource::Point {
                position,
                intensity,
            } => {
                let d = spherefit::linalg::sub(position, card.center);
                intensity.map(|i| i / dot(d, d))
            }
            LightSource::Directional { irradiance, .. } => irradiance,
        };
        let radiance = irradiance.map(|e| card.albedo / core::f64::consts::PI * e * cos);
        let lo = radiance.map(|r| r / CARD_MARGIN);
        let hi = radiance.map(|r| r * CARD_MARGIN);
        range.holds(lo) && range.holds(hi)
    }

    /// The radiance the bracket measures: a channel is valid when some exposure gives it a
    /// code of positive merge weight, so from the lowest such code at the longest exposure
    /// to the highest at the shortest. Everything, for a source of merged HDR images.
    fn sample_range(&self) -> SampleRange {
        let Some(r) = self.merger.response() else {
            return SampleRange::ALL;
        };
        if self.merged_source {
            return SampleRange::ALL;
        }
        let t_min = self
            .plan
            .exposures_s
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let t_max = self.plan.exposures_s.iter().copied().fold(0.0, f64::max);
        let mut low = [0.0f64; 3];
        let mut high = [f64::INFINITY; 3];
        for c in 0..3 {
            let weighted: Vec<u16> = (0..=r.max_code())
                .filter(|&z| r.weight_in(c, z) > 0.0)
                .collect();
            if let (Some(&lo), Some(&hi)) = (weighted.first(), weighted.last()) {
                low[c] = (r.log_exposure(c, lo) as f64).exp() / t_max;
                high[c] = (r.log_exposure(c, hi) as f64).exp() / t_min;
            }
        }
        SampleRange { low, high }
    }

    /// The candidate farthest from every position so far (the first of equals).
    fn farthest(&self, left: &[f64]) -> f64 {
        let gap = |c: f64| {
            self.commanded
                .iter()
                .map(|p| (p - c).abs())
                .fold(f64::INFINITY, f64::min)
        };
        left.iter()
            .copied()
            .fold(None::<f64>, |b, c| match b {
                Some(b) if !(gap(c) > gap(b)) => Some(b),
                _ => Some(c),
            })
            .unwrap_or(left[0])
    }

    /// `plan.json`: the plan, every position's choice with the candidates it scored, and
    /// why the plan stopped.
    pub(super) fn plan_json(&self) -> serde_json::Value {
        let Some(plan) = &self.plan.adaptive else {
            return serde_json::Value::Null;
        };
        let stopped = self
            .stopped
            .clone()
            .unwrap_or_else(|| format!("max_positions reached ({} positions)", plan.max_positions));
        let positions: Vec<serde_json::Value> = self
            .decisions
            .iter()
            .map(|d| {
                json!({
                    "k": d.k,
                    "position": d.position,
                    "reason": d.choice.reason,
                    "worst_rel_sigma": d.choice.worst_rel_sigma,
                    "worst_parameter": d.choice.worst_parameter,
                    "predicted_rel_sigma": d.choice.predicted_rel_sigma,
                    "candidates": d.candidates.iter().map(|c| json!({
                        "position": c.position,
                        "predicted_rel_sigma": c.predicted_rel_sigma,
                        "samples": c.samples,
                        "out_of_range": c.out_of_range,
                    })).collect::<Vec<_>>(),
                })
            })
            .collect();
        let last = self.fitter.as_ref().and_then(|(f, _)| {
            let e = f.estimate()?;
            let c = f.covariance(NoiseModel::PerSample)?;
            Some(worst(&relative_sigma(&c, e)))
        });
        json!({
            "plan": "adaptive",
            "opening": plan.opening,
            "target_rel_sigma": plan.target_rel_sigma,
            "max_positions": plan.max_positions,
            "positions": positions,
            "stopped": stopped,
            "final_worst_rel_sigma": last.map(|(w, _)| w),
            "final_worst_parameter": last.map(|(_, j)| param_name(j)),
        })
    }
}

/// The largest relative σ of the ρd's, the ρs's and the β's: `rho_d 0.0012, rho_s ...`.
fn describe_groups(rel: &[f64]) -> String {
    let group = |g: usize| {
        rel.iter()
            .enumerate()
            .filter(|(j, v)| v.is_finite() && (j % 7).min(6) / 3 == g)
            .map(|(_, v)| *v)
            .fold(f64::NAN, f64::max)
    };
    format!(
        "rho_d {:.4}, rho_s {:.4}, beta {:.4}",
        group(0),
        group(1),
        group(2)
    )
}

/// Relative σ `σ / |value|` of each of the 7K parameters (`NaN` where the model does not
/// fit it).
fn relative_sigma(c: &spherefit::fit::Covariance, e: &spherefit::fit::Estimate) -> Vec<f64> {
    let k = c.materials;
    let mut rel = vec![f64::NAN; 7 * k];
    for m in 0..k {
        let (Some(s), Some(mat)) = (c.sigma(m), e.materials.get(m)) else {
            continue;
        };
        for ch in 0..3 {
            rel[7 * m + ch] = s.rho_d[ch] / mat.rho_d[ch].abs();
            if s.rho_s[ch] > 0.0 {
                rel[7 * m + 3 + ch] = s.rho_s[ch] / mat.rho_s[ch].abs();
            }
        }
        if s.beta > 0.0 {
            rel[7 * m + 6] = s.beta / mat.beta.abs();
        }
    }
    rel
}

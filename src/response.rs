//! Camera response: the map from a pixel code `Z` to log exposure `g(Z) = ln(E·t)`, and the
//! weight each code gets in a merge.
//!
//! Two kinds ([`Response`]):
//! - **Linear** (raw or linear cameras, 16-bit linear PNGs): `g(Z) = ln((Z − black) /
//!   (max − black))`, i.e. exposure in full-scale units. The weight rises with the code
//!   (in the log domain a shot-noise-limited sample's variance falls as 1/Z), then falls to 0
//!   over the top 1/16 of the range, where real sensors stop being linear.
//! - **Table** (any monotonic camera curve): `g` tabulated per channel for every code,
//!   recovered by [`ResponseSampler`] with Debevec & Malik's least squares (SIGGRAPH 1997):
//!   data rows `w(Z_ij)·(g(Z_ij) − ln E_i − ln t_j)`, smoothness rows
//!   `λ·w(z)·g''(z)`, and `g(mid) = 0` to fix the arbitrary offset. Hat weights over
//!   `black..=max` per channel, where `black` is the channel's detected information floor:
//!   the codes that more exposure fails to raise (a film's fog and grain, a sensor's black
//!   level and read noise). On the Memorial Church scans it is detected at codes 15, 20, 19
//!   (R, G, B; the fog peaks at 13, 18, 16); weighting those codes, as a plain hat from 0
//!   does, pulls dark pixels bright: it is most of the gap between 0.984 and 0.9997
//!   log-luminance correlation with Debevec's own merge.
//!
//! Guarantees: [`Response::weight_in`] is exactly 0 for the black code(s) and the clipped
//! code (the maximum), so clipped and black pixels never count. A recovered table is monotonic
//! non-decreasing (enforced by pooling adjacent violators, then verified), and
//! `g(mid) = 0` exactly.
//!
//! The sampler is streaming: it records the codes of a fixed set of candidate pixels as each
//! frame arrives (a few kilobytes per frame), never the frames. At solve time it picks, per
//! channel, samples that span the radiance range (stratified by the sum of a candidate's
//! codes over the bracket, which is monotonic in scene radiance), preferring candidates in
//! smooth neighbourhoods. The normal equations are reduced to the `g` unknowns with a Schur
//! complement (each sample's `ln E_i` couples only to its own rows), so the solve is one
//! `(max+1)²` Cholesky whatever the number of samples.

use crate::image::{is_invalid_colour, BracketFormat, FrameMismatch, FrameView};
use crate::linalg::{cholesky_in_place, cholesky_solve_in_place};
use crate::rng::XorShift64;
use alloc::vec;
use alloc::vec::Vec;
use core::fmt;

/// Deepest code for which a table is recovered: the solve is a dense `(2^bits)²` system.
pub const MAX_TABLE_BITS: u8 = 10;

/// Why a frame could not be sampled, a response not recovered, or a table not used.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum ResponseError {
    /// The frame does not fit the bracket (exposure, size, channels, bit depth).
    Frame(FrameMismatch),
    /// A tabulated response is only recovered for codes of at most [`MAX_TABLE_BITS`]
    /// bits; use a linear response for deeper data.
    UnsupportedBitDepth(u8),
    /// A parameter (λ, black level, table length or value) is out of range.
    InvalidParameter,
    /// Response recovery needs at least two frames with different exposures.
    TooFewFrames(usize),
    /// Too few sample pixels are well exposed in two or more frames.
    TooFewSamples(usize),
    /// The least-squares system was singular (e.g. all exposures equal).
    Singular,
    /// A supplied response table is not monotonic non-decreasing.
    NotMonotonic,
}

impl fmt::Display for ResponseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ResponseError::Frame(e) => fmt::Display::fmt(e, f),
            ResponseError::UnsupportedBitDepth(b) => write!(
                f,
                "{b}-bit codes: response recovery supports at most {MAX_TABLE_BITS} bits; use a linear response"
            ),
            ResponseError::InvalidParameter => write!(f, "parameter out of range"),
            ResponseError::TooFewFrames(n) => write!(
                f,
                "{n} frame(s): response recovery needs at least 2 exposures"
            ),
            ResponseError::TooFewSamples(n) => write!(
                f,
                "only {n} sample pixel(s) are well exposed in two or more frames"
            ),
            ResponseError::Singular => write!(f, "least-squares system is singular"),
            ResponseError::NotMonotonic => write!(f, "response table is not monotonic"),
        }
    }
}

impl core::error::Error for ResponseError {}

impl From<FrameMismatch> for ResponseError {
    fn from(e: FrameMismatch) -> Self {
        ResponseError::Frame(e)
    }
}

/// A camera response; see the module doc.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Response {
    /// Linear codes with a black level.
    Linear {
        /// Bits per sample (1..=16).
        bit_depth: u8,
        /// Code of zero exposure; codes at or below it have weight 0.
        black: u16,
    },
    /// Tabulated `g` per channel (R, G, B), one entry per code `0..=max`.
    Table {
        /// Bits per sample (1..=[`MAX_TABLE_BITS`]).
        bit_depth: u8,
        /// Per channel, the highest code that carries no information (a film's fog floor
        /// plus its grain, a sensor's black level plus read noise): weight 0 at and below it.
        black: [u16; 3],
        /// `g[c][z]` = ln exposure of code `z` in channel `c`.
        g: [Vec<f32>; 3],
    },
}

impl Response {
    /// A linear response with black level 0.
    pub fn linear(bit_depth: u8) -> Self {
        Response::Linear {
            bit_depth: bit_depth.clamp(1, 16),
            black: 0,
        }
    }

    /// A tabulated response, checked: bit depth 1..=[`MAX_TABLE_BITS`], `2^bits` finite
    /// entries per channel, monotonic non-decreasing, black levels below the maximum.
    pub fn from_table(
        bit_depth: u8,
        black: [u16; 3],
        g: [Vec<f32>; 3],
    ) -> Result<Self, ResponseError> {
        if bit_depth == 0 || bit_depth > MAX_TABLE_BITS {
            return Err(ResponseError::UnsupportedBitDepth(bit_depth));
        }
        let n = 1usize << bit_depth;
        if black.iter().any(|&b| b as usize >= n - 1) {
            return Err(ResponseError::InvalidParameter);
        }
        for t in &g {
            if t.len() != n || t.iter().any(|v| !v.is_finite()) {
                return Err(ResponseError::InvalidParameter);
            }
            if t.windows(2).any(|p| p[1] < p[0]) {
                return Err(ResponseError::NotMonotonic);
            }
        }
        Ok(Response::Table {
            bit_depth,
            black,
            g,
        })
    }

    /// Bits per sample of the codes this response reads.
    pub fn bit_depth(&self) -> u8 {
        match self {
            Response::Linear { bit_depth, .. } | Response::Table { bit_depth, .. } => *bit_depth,
        }
    }

    /// Largest code: `2^bit_depth − 1`.
    pub fn max_code(&self) -> u16 {
        ((1u32 << self.bit_depth().clamp(1, 16)) - 1) as u16
    }

    /// `g(Z)`: ln exposure (relative units × seconds) of `code` in `channel` (0 = R, 1 = G,
    /// 2 = B; grey frames use 0). Codes above the maximum read as the maximum. Defined
    /// (finite) for every code, including those of weight 0, which a merge ignores: for
    /// a linear response, codes at or below black read as half a code above black.
    pub fn log_exposure(&self, channel: usize, code: u16) -> f32 {
        let max = self.max_code();
        let z = code.min(max);
        match self {
            Response::Linear { black, .. } => {
                let black = (*black).min(max - 1);
                let range = (max - black) as f64;
                let v = if z > black { (z - black) as f64 } else { 0.5 };
                libm::log(v / range) as f32
            }
            Response::Table { g, .. } => g
                .get(channel.min(2))
                .and_then(|t| t.get(z as usize))
                .copied()
                .unwrap_or(0.0),
        }
    }

    /// Merge weight of `code` in the most permissive channel, in [0, 1]: exactly 0 for
    /// black and clipped codes. See [`weight_in`](Self::weight_in).
    pub fn weight(&self, code: u16) -> f32 {
        (0..3).map(|c| self.weight_in(c, code)).fold(0.0, f32::max)
    }

    /// Merge weight of `code` in `channel`, in [0, 1]: exactly 0 for black and clipped
    /// codes. Table: the hat `min(z − black, max − z) / ((max − black) / 2)`, 0 at and
    /// below the channel's black code and at the maximum. Linear: see the module doc.
    pub fn weight_in(&self, channel: usize, code: u16) -> f32 {
        let max = self.max_code();
        match self {
            Response::Table { black, .. } => hat_from(code, black[channel.min(2)], max),
            Response::Linear { black, .. } => {
                let black = (*black).min(max - 1);
                if code <= black || code >= max {
                    return 0.0;
                }
                let range = (max - black) as f32;
                let x = (code - black) as f32 / range;
                // Knee: the top 1/16 of the range ramps down to 0 at the clipped code.
                let knee = 15.0 / 16.0;
                if x <= knee {
                    x
                } else {
                    knee * (1.0 - x) / (1.0 - knee)
                }
            }
        }
    }

    /// `g` for every code `0..=max` of `channel`, for export (CSV, plots).
    pub fn table(&self, channel: usize) -> Vec<f32> {
        (0..=self.max_code())
            .map(|z| self.log_exposure(channel, z))
            .collect()
    }

    /// True if `g` is non-decreasing in every channel.
    pub fn is_monotonic(&self) -> bool {
        (0..3).all(|c| self.table(c).windows(2).all(|p| p[1] >= p[0]))
    }
}

/// The hat over `black..=max`: 0 at and below `black` and at `max`, 1 in the middle.
fn hat_from(code: u16, black: u16, max: u16) -> f32 {
    if code <= black || code >= max {
        return 0.0;
    }
    let lo = (code - black) as f32;
    let hi = (max - code) as f32;
    lo.min(hi) / ((max - black) as f32 * 0.5)
}

/// Sample count for which `lambda` is taken as given (Debevec & Malik's 1997 example used
/// about 50 pixels).
pub const LAMBDA_REF_SAMPLES: f64 = 50.0;

/// Default smoothness λ (for [`LAMBDA_REF_SAMPLES`] samples). Measured on the synthetic
/// `stripes` scene at 1280×960, 1000 samples, as the worst |Δg| (R, G, B) over codes
/// 20..236 against the true curve after the best offset:
/// - bracket 1/500, 1/160, 1/40, 1/8 s: 0.20, 0.22, 0.44% at λ = 10; 1.94, 1.94, 1.71% at
///   λ = 50, where the smoothness bends the curve's toe and shoulder;
/// - bracket 1/500 s, 2 stops apart (geometric, which leaves a ripple of one exposure step
///   that only the smoothness suppresses): 0.90, 0.79, 0.59% at λ = 10; 2.13, 2.32, 2.05%
///   at λ = 50.
pub const DEFAULT_LAMBDA: f64 = 10.0;

/// Observations a code needs before the floor test trusts it.
const FLOOR_MIN_PAIRS: usize = 10;

/// Candidate pixels recorded per requested sample: enough that every part of the range
/// finds a smooth candidate, few enough that the per-frame record stays small.
const CANDIDATES_PER_SAMPLE: usize = 32;

/// Collects samples for response recovery from frames as they arrive; see the module doc.
#[derive(Debug, Clone)]
pub struct ResponseSampler {
    width: u32,
    height: u32,
    samples: usize,
    /// Row-major pixel index of each candidate.
    candidates: Vec<u32>,
    /// Per frame, per candidate, 3 codes (grey repeated).
    codes: Vec<u16>,
    /// Per candidate and channel, Σ over frames of |4·z − neighbours| / max: edges score high.
    rough: Vec<[f32; 3]>,
    /// Candidates that showed the invalid colour.
    masked: Vec<bool>,
    ln_t: Vec<f64>,
    /// Channels and bit depth of the first frame.
    format: BracketFormat,
    invalid_colour: Option<[u16; 3]>,
}

impl ResponseSampler {
    /// A sampler for `width × height` frames that will solve with about `samples` pixels
    /// per channel (Debevec & Malik need `samples × (frames − 1) > max code`; 50–200 is
    /// typical). Candidate positions are a deterministic jittered grid.
    pub fn new(width: u32, height: u32, samples: usize) -> Self {
        let n = width as usize * height as usize;
        let want = samples
            .saturating_mul(CANDIDATES_PER_SAMPLE)
            .clamp(1, n.max(1));
        // Jittered grid of about `want` cells over the image.
        let aspect = width.max(1) as f64 / height.max(1) as f64;
        let gx = (libm::sqrt(want as f64 * aspect) as usize).clamp(1, width.max(1) as usize);
        let gy = want.div_ceil(gx).clamp(1, height.max(1) as usize);
        let mut rng = XorShift64::new(0x5EED_D0B5);
        let mut candidates = Vec::with_capacity(gx * gy);
        if n > 0 {
            for j in 0..gy {
                let y0 = j * height as usize / gy;
                let y1 = ((j + 1) * height as usize / gy).max(y0 + 1);
                for i in 0..gx {
                    let x0 = i * width as usize / gx;
                    let x1 = ((i + 1) * width as usize / gx).max(x0 + 1);
                    let x = x0 + rng.below((x1 - x0) as u64) as usize;
                    let y = y0 + rng.below((y1 - y0) as u64) as usize;
                    candidates.push((y * width as usize + x) as u32);
                }
            }
        }
        let m = candidates.len();
        ResponseSampler {
            width,
            height,
            samples: samples.max(1),
            candidates,
            codes: Vec::new(),
            rough: vec![[0.0; 3]; m],
            masked: vec![false; m],
            ln_t: Vec::new(),
            format: BracketFormat::default(),
            invalid_colour: None,
        }
    }

    /// Pixels of exactly this colour are invalid input and are never sampled (see
    /// [`crate::hdr::HdrAccumulator::set_invalid_colour`]).
    pub fn set_invalid_colour(&mut self, colour: Option<[u16; 3]>) {
        self.invalid_colour = colour;
    }

    /// Frames added so far.
    pub fn frames(&self) -> usize {
        self.ln_t.len()
    }

    /// Forgets every frame added (a bracket abandoned half-way); the candidate pixels and
    /// the invalid colour stay.
    pub fn reset(&mut self) {
        self.codes.clear();
        self.rough.iter_mut().for_each(|r| *r = [0.0; 3]);
        self.masked.iter_mut().for_each(|m| *m = false);
        self.ln_t.clear();
        self.format.reset();
    }

    /// Records the candidates' codes in one frame exposed for `exposure_s` seconds.
    pub fn add(&mut self, frame: &FrameView, exposure_s: f64) -> Result<(), ResponseError> {
        self.format
            .check(frame, exposure_s, (self.width, self.height), None)?;
        let t = exposure_s;
        let (w, h) = (self.width as usize, self.height as usize);
        let ch = frame.channels() as usize;
        let s = frame.samples();
        let inv_max = 1.0 / frame.max_code() as f32;
        self.codes.reserve(self.candidates.len() * 3);
        for (k, &p) in self.candidates.iter().enumerate() {
            let p = p as usize;
            let (x, y) = (p % w, p / w);
            let px = &s[p * ch..p * ch + ch];
            if let Some(colour) = self.invalid_colour {
                if is_invalid_colour(px, colour) {
                    self.masked[k] = true;
                }
            }
            let at = |q: usize, c: usize| s[q * ch + c.min(ch - 1)] as f32;
            let left = if x > 0 { p - 1 } else { p };
            let right = if x + 1 < w { p + 1 } else { p };
            let up = if y > 0 { p - w } else { p };
            let down = if y + 1 < h { p + w } else { p };
            for c in 0..3 {
                let z = at(p, c);
                self.codes.push(z as u16);
                let lap = 4.0 * z - at(left, c) - at(right, c) - at(up, c) - at(down, c);
                self.rough[k][c] += libm::fabsf(lap) * inv_max;
            }
        }
        self.ln_t.push(libm::log(t));
        Ok(())
    }

    /// Recovers a tabulated response (Debevec–Malik per channel, hat weights over the
    /// channel's detected black code..max, `g(mid) = 0`), monotonic non-decreasing.
    ///
    /// `lambda` is Debevec's smoothness weight for [`LAMBDA_REF_SAMPLES`] samples; the
    /// solve scales it by √(samples / that), so more samples do not weaken the smoothness.
    /// This matters: with exposure times in geometric progression (a usual bracket) the data
    /// leave a periodic component of `g` (period: one exposure step) undetermined
    /// (Grossberg & Nayar 2003), and only the smoothness term suppresses it.
    pub fn solve(&self, lambda: f64) -> Result<Response, ResponseError> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(ResponseError::InvalidParameter);
        }
        let Some((channels, bit_depth)) = self.format.first() else {
            return Err(ResponseError::TooFewFrames(0));
        };
        if bit_depth > MAX_TABLE_BITS {
            return Err(ResponseError::UnsupportedBitDepth(bit_depth));
        }
        let frames = self.ln_t.len();
        if frames < 2 {
            return Err(ResponseError::TooFewFrames(frames));
        }
        if self.ln_t.iter().all(|&l| l == self.ln_t[0]) {
            return Err(ResponseError::Singular);
        }
        let max = ((1u32 << bit_depth) - 1) as u16;
        let solve_channels = if channels == 1 { 1 } else { 3 };
        let mut g: [Vec<f32>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        let mut black = [0u16; 3];
        for c in 0..solve_channels {
            black[c] = self.detect_black(c, max);
            let chosen = self.choose_samples(c, black[c], max);
            if chosen.len() < 2 {
                return Err(ResponseError::TooFewSamples(chosen.len()));
            }
            g[c] = self.gsolve(c, &chosen, black[c], max, lambda)?;
        }
        if solve_channels == 1 {
            g[1] = g[0].clone();
            g[2] = g[0].clone();
            black = [black[0]; 3];
        }
        Response::from_table(bit_depth, black, g)
    }

    fn code(&self, frame: usize, cand: usize, c: usize) -> u16 {
        self.codes[(frame * self.candidates.len() + cand) * 3 + c]
    }

    /// The channel's information floor: the highest code below max/4 up to which, for
    /// every code seen often enough (≥ [`FLOOR_MIN_PAIRS`] times as the darker of two frames
    /// about 2× or more apart in exposure), more exposure mostly fails to raise the code (in
    /// over half of the pairs the brighter frame's code is at most 2 higher). Such codes are
    /// noise around a floor (film fog and grain, black level and read noise) and carry no
    /// information about exposure; a response without a floor gives 0.
    fn detect_black(&self, c: usize, max: u16) -> u16 {
        let frames = self.ln_t.len();
        let mut order: Vec<usize> = (0..frames).collect();
        order.sort_by(|&a, &b| {
            self.ln_t[a]
                .partial_cmp(&self.ln_t[b])
                .unwrap_or(core::cmp::Ordering::Equal)
        });
        let top = (max / 4) as usize;
        let mut total = vec![0usize; top + 1];
        let mut stuck = vec![0usize; top + 1];
        // Pairs: each frame with the first frame about 2× longer or more (finer brackets
        // skip ahead). Past its first few codes a real response moves a code by more than 2
        // over one stop (a γ = 1/2.2 curve moves code 6 to 8.2); a floor does not. Pairs
        // further apart would miss the floor's upper edge, where a film's toe rises slowly.
        let pairs: Vec<(usize, usize)> = (0..frames)
            .filter_map(|a| {
                let b = (a + 1..frames)
                    .find(|&b| self.ln_t[order[b]] - self.ln_t[order[a]] >= libm::log(1.98))?;
                Some((order[a], order[b]))
            })
            .collect();
        for k in (0..self.candidates.len()).filter(|&k| !self.masked[k]) {
            for &(pa, pb) in &pairs {
                let (lo, hi) = (self.code(pa, k, c), self.code(pb, k, c));
                if (lo as usize) <= top {
                    total[lo as usize] += 1;
                    if hi <= lo.saturating_add(2) {
                        stuck[lo as usize] += 1;
                    }
                }
            }
        }
        let mut black = 0u16;
        for z in 0..=top {
            if total[z] < FLOOR_MIN_PAIRS {
                continue;
            }
            if stuck[z] * 2 > total[z] {
                black = z as u16;
            } else {
                break;
            }
        }
        black
    }

    /// Per channel: candidates well exposed (hat weight > 0) in at least two frames,
    /// stratified into `samples` bins by Σ_j Z_ij, the smoothest one from each bin.
    fn choose_samples(&self, c: usize, black: u16, max: u16) -> Vec<usize> {
        let frames = self.ln_t.len();
        let mut usable: Vec<(u32, usize)> = (0..self.candidates.len())
            .filter(|&k| !self.masked[k])
            .filter_map(|k| {
                let mut sum = 0u32;
                let mut good = 0;
                for j in 0..frames {
                    let z = self.code(j, k, c);
                    sum += z as u32;
                    if hat_from(z, black, max) > 0.0 {
                        good += 1;
                    }
                }
                (good >= 2).then_some((sum, k))
            })
            .collect();
        if usable.is_empty() {
            return Vec::new();
        }
        usable.sort_unstable();
        let lo = usable[0].0 as f64;
        let hi = usable[usable.len() - 1].0 as f64;
        let bins = self.samples;
        let mut chosen = Vec::with_capacity(bins);
        let mut start = 0;
        for b in 0..bins {
            let edge = lo + (hi - lo) * (b + 1) as f64 / bins as f64;
            let mut end = start;
            while end < usable.len() && (usable[end].0 as f64 <= edge || b + 1 == bins) {
                end += 1;
            }
            if let Some(&(_, k)) = usable[start..end].iter().min_by(|a, b| {
                self.rough[a.1][c]
                    .partial_cmp(&self.rough[b.1][c])
                    .unwrap_or(core::cmp::Ordering::Equal)
            }) {
                chosen.push(k);
            }
            start = end;
        }
        chosen
    }

    /// Debevec–Malik least squares for one channel, reduced to the `g` unknowns.
    fn gsolve(
        &self,
        c: usize,
        chosen: &[usize],
        black: u16,
        max: u16,
        lambda: f64,
    ) -> Result<Vec<f32>, ResponseError> {
        let n = max as usize + 1;
        // λ is Debevec's for LAMBDA_REF_SAMPLES samples; scaled so that the balance of data
        // and smoothness does not depend on the sample count (see `solve`).
        let lambda = lambda * libm::sqrt(chosen.len() as f64 / LAMBDA_REF_SAMPLES);
        // S = G − Σ_i b_i b_iᵀ / D_i and r = rhs_g − Σ_i b_i rhs_e,i / D_i (module doc).
        let mut s = vec![0.0f64; n * n];
        let mut r = vec![0.0f64; n];
        let mut b: Vec<(usize, f64)> = Vec::with_capacity(self.ln_t.len());
        for &k in chosen {
            b.clear();
            let (mut d, mut rhs_e) = (0.0, 0.0);
            for (j, &lt) in self.ln_t.iter().enumerate() {
                let z = self.code(j, k, c).min(max) as usize;
                let w = hat_from(z as u16, black, max) as f64;
                let w2 = w * w;
                if w2 == 0.0 {
                    continue;
                }
                s[z * n + z] += w2;
                r[z] += w2 * lt;
                d += w2;
                rhs_e -= w2 * lt;
                match b.iter_mut().find(|e| e.0 == z) {
                    Some(e) => e.1 -= w2,
                    None => b.push((z, -w2)),
                }
            }
            if d == 0.0 {
                continue;
            }
            for &(z1, v1) in &b {
                r[z1] -= v1 * rhs_e / d;
                for &(z2, v2) in &b {
                    s[z1 * n + z2] -= v1 * v2 / d;
                }
            }
        }
        // Smoothness: λ·w(z)·(g[z−1] − 2g[z] + g[z+1]) for interior codes. A small floor
        // on w keeps codes at or below black (no data rows) determined: g runs straight there.
        for z in 1..n - 1 {
            let a = (lambda * hat_from(z as u16, black, max) as f64).max(1e-3);
            let a2 = a * a;
            let idx = [z - 1, z, z + 1];
            let coef = [1.0, -2.0, 1.0];
            for p in 0..3 {
                for q in 0..3 {
                    s[idx[p] * n + idx[q]] += a2 * coef[p] * coef[q];
                }
            }
        }
        // g(mid) = 0 fixes the offset.
        let mid = n / 2;
        s[mid * n + mid] += 1.0;
        if !cholesky_in_place(&mut s, n, n, 0.0) {
            return Err(ResponseError::Singular);
        }
        cholesky_solve_in_place(&s, n, n, &mut r);
        let mut g = r;
        let offset = g[mid];
        g.iter_mut().for_each(|v| *v -= offset);
        let weights: Vec<f64> = (0..n)
            .map(|z| hat_from(z as u16, black, max) as f64 + 1e-3)
            .collect();
        pool_adjacent_violators(&mut g, &weights);
        let offset = g[mid];
        let out: Vec<f32> = g.iter().map(|v| (v - offset) as f32).collect();
        if out.iter().any(|v| !v.is_finite()) || out.windows(2).any(|p| p[1] < p[0]) {
            return Err(ResponseError::Singular);
        }
        Ok(out)
    }
}

/// Weighted isotonic regression in place: the closest non-decreasing sequence (pool
/// adjacent violators). A no-op on a sequence that is already monotonic.
fn pool_adjacent_violators(v: &mut [f64], w: &[f64]) {
    // Blocks of (mean, weight, length).
    let mut blocks: Vec<(f64, f64, usize)> = Vec::with_capacity(v.len());
    for (&x, &wx) in v.iter().zip(w) {
        blocks.push((x, wx, 1));
        while blocks.len() >= 2 {
            let (m2, w2, l2) = blocks[blocks.len() - 1];
            let (m1, w1, l1) = blocks[blocks.len() - 2];
            if m1 <= m2 {
                break;
            }
            blocks.pop();
            let wt = w1 + w2;
            let last = blocks.len() - 1;
            blocks[last] = ((m1 * w1 + m2 * w2) / wt, wt, l1 + l2);
        }
    }
    let mut i = 0;
    for (m, _, l) in blocks {
        for x in &mut v[i..i + l] {
            *x = m;
        }
        i += l;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Recovered ln-exposure error on an exactly invertible 8-bit curve without noise.
    const TOL_G_NOISELESS: f64 = 0.02;

    #[test]
    fn weights_are_zero_at_black_and_clip() {
        for r in [Response::linear(8), Response::linear(16)] {
            let max = r.max_code();
            assert_eq!(r.weight(0), 0.0);
            assert_eq!(r.weight(max), 0.0);
            assert!(r.weight(max / 2) > 0.0);
        }
        let t = Response::from_table(
            8,
            [0; 3],
            [
                (0..256).map(|z| z as f32).collect(),
                vec![0.0; 256],
                vec![0.0; 256],
            ],
        )
        .unwrap();
        assert_eq!(t.weight(0), 0.0);
        assert_eq!(t.weight(255), 0.0);
        assert_eq!(t.weight(128), 127.0 / 127.5);
        assert!(t.is_monotonic());
        assert_eq!(
            Response::from_table(8, [0; 3], [vec![1.0, 0.0], vec![], vec![]]),
            Err(ResponseError::InvalidParameter)
        );
    }

    #[test]
    fn linear_g_is_log_full_scale() {
        let r = Response::linear(16);
        assert_eq!(r.log_exposure(0, 65535), 0.0);
        assert!((r.log_exposure(2, 32768) as f64 - libm::log(32768.0 / 65535.0)).abs() < 1e-6);
    }

    #[test]
    fn pav_makes_monotonic() {
        let mut v = [0.0, 2.0, 1.0, 3.0];
        pool_adjacent_violators(&mut v, &[1.0; 4]);
        assert_eq!(v, [0.0, 1.5, 1.5, 3.0]);
    }

    #[test]
    fn gsolve_recovers_gamma_curve() {
        // Z = 255·(E·t)^(1/2.2), a ramp of radiances, 6 exposures one stop apart.
        let (w, h) = (64u32, 16u32);
        let n = (w * h) as usize;
        let mut sampler = ResponseSampler::new(w, h, 100);
        let times = [
            1.0 / 64.0,
            1.0 / 32.0,
            1.0 / 16.0,
            1.0 / 8.0,
            1.0 / 4.0,
            1.0 / 2.0,
        ];
        for &t in &times {
            let data: Vec<u16> = (0..n)
                .flat_map(|i| {
                    let e = libm::exp(-6.0 + 8.0 * i as f64 / n as f64);
                    let z = (255.0 * libm::pow((e * t).min(1.0), 1.0 / 2.2)).round() as u16;
                    [z, z, z]
                })
                .collect();
            let f = FrameView::new_checked(&data, w, h, 3, 8).unwrap();
            sampler.add(&f, t).unwrap();
        }
        let r = sampler.solve(10.0).unwrap();
        assert!(r.is_monotonic());
        assert_eq!(r.log_exposure(0, 128), 0.0);
        let truth = |z: f64| 2.2 * libm::log(z / 255.0);
        for z in 40..220u16 {
            let want = truth(z as f64) - truth(128.0);
            let got = r.log_exposure(1, z) as f64;
            assert!(
                (got - want).abs() < TOL_G_NOISELESS,
                "z {z}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn floor_is_detected_only_where_codes_stick() {
        // A ramp through Z = 255·(E·t)^(1/2.2) plus a fog floor: Z = max(Z, 13 + noise).
        let (w, h) = (64u32, 16u32);
        let n = (w * h) as usize;
        let mut rng = XorShift64::new(9);
        let times = [1.0 / 64.0, 1.0 / 16.0, 1.0 / 4.0, 1.0];
        let mut plain = ResponseSampler::new(w, h, 50);
        let mut fogged = ResponseSampler::new(w, h, 50);
        for &t in &times {
            let z: Vec<f64> = (0..n)
                .map(|i| {
                    let e = libm::exp(-7.0 + 9.0 * i as f64 / n as f64);
                    255.0 * libm::pow((e * t).min(1.0), 1.0 / 2.2)
                })
                .collect();
            let a: Vec<u16> = z.iter().flat_map(|&v| [v.round() as u16; 3]).collect();
            let b: Vec<u16> = z
                .iter()
                .flat_map(|&v| {
                    let fog = 13.0 + (rng.below(3) as f64 - 1.0);
                    [v.max(fog).round() as u16; 3]
                })
                .collect();
            plain
                .add(&FrameView::new_checked(&a, w, h, 3, 8).unwrap(), t)
                .unwrap();
            fogged
                .add(&FrameView::new_checked(&b, w, h, 3, 8).unwrap(), t)
                .unwrap();
        }
        // Without fog only the first codes stick (4× exposure moves a γ = 1/2.2 code 1 to 2,
        // 2 to 4): they carry almost no information either.
        let plain_black = plain.detect_black(0, 255);
        assert!(plain_black <= 2, "no floor, but black {plain_black}");
        let black = fogged.detect_black(0, 255);
        assert!((13..=20).contains(&black), "fog floor detected at {black}");
    }

    #[test]
    fn solve_needs_two_distinct_exposures() {
        let data = [100u16; 3 * 16];
        let f = FrameView::new_checked(&data, 4, 4, 3, 8).unwrap();
        let mut s = ResponseSampler::new(4, 4, 10);
        assert_eq!(s.solve(10.0), Err(ResponseError::TooFewFrames(0)));
        s.add(&f, 1.0).unwrap();
        assert_eq!(s.solve(10.0), Err(ResponseError::TooFewFrames(1)));
        s.add(&f, 1.0).unwrap();
        assert_eq!(s.solve(10.0), Err(ResponseError::Singular));
        assert_eq!(s.solve(f64::NAN), Err(ResponseError::InvalidParameter));
        let f16 = FrameView::new_checked(&data, 4, 4, 3, 16).unwrap();
        let mut s = ResponseSampler::new(4, 4, 10);
        s.add(&f16, 1.0).unwrap();
        s.add(&f16, 2.0).unwrap();
        assert_eq!(s.solve(10.0), Err(ResponseError::UnsupportedBitDepth(16)));
    }
}

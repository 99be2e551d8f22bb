//! The LM solver (`spherefit::lm`) against the NIST StRD nonlinear least-squares problems
//! (`../shared/data/nist-strd`, all 27, both starts), compared with the certified values.
//!
//! Derivatives are exact: every model is written once, generic over a forward-mode dual
//! number (value + gradient), so the Jacobian rows are analytic, not finite differences.
//!
//! Accuracy is the log relative error LRE = −log10(|b − b*| / |b*|) (capped at
//! [`LRE_CAP`]), taken as the minimum over the parameters; a problem is *reached* when that
//! minimum is at least [`LRE_MIN`]. Problems that are not reached from a start are listed in
//! [`EXPECTED_FAILURES`] with the reason; the test fails if any other problem is not reached
//! (a regression), or if a reached start's residual sum of squares differs from the
//! certified one in its first [`RSS_DIGITS`] significant digits (but for
//! [`RSS_EXCEPTIONS`]), and it prints the whole table.
use spherefit::lm::{minimize, LmOptions, Residuals};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Minimum LRE (digits) over the parameters for a problem to count as reached. NIST StRD
/// studies call 4 digits solved (McCullough 1999); every start that converges reaches 6.47
/// or more here (the least: Nelson from start 2), so regressions are caught at 6.
const LRE_MIN: f64 = 6.0;
/// Where a start is reached, the residual sum of squares must match the certified one to
/// this many significant digits (LRE), except for [`RSS_EXCEPTIONS`]; every such start
/// reaches 10 or more.
const RSS_DIGITS: f64 = 6.0;
/// LREs are capped here (certified values have 11 significant digits).
const LRE_CAP: f64 = 11.0;

/// (problem, start) pairs that do not reach [`LRE_MIN`], with why.
const EXPECTED_FAILURES: &[(&str, usize, &str)] = &[(
    "BoxBOD",
    1,
    "start b = (1, 1): exp(-b2 x) with x in 1..10 is already flat, LM walks b2 up the \
     plateau (b2 -> large, b1 -> mean y, RSS 9771.5 vs 1168.0); a known hard start that MINPACK-\
     based solvers are reported to fail too (not re-measured here)",
)];

/// Problems whose certified RSS a double-precision fit cannot reproduce to
/// [`RSS_DIGITS`], with why.
const RSS_EXCEPTIONS: &[(&str, &str)] = &[(
    "Lanczos1",
    "certified RSS 1.4307867721e-25: the data are exact to 13 digits, so the residuals are \
     ~1e-13, at the rounding of y (up to 2.5) itself; the sum of their squares is rounding \
     noise (reached: 1.43e-25 to 2.7 digits, from both starts, with the parameters to 10.6)",
)];

const MAXP: usize = 9;

#[derive(Clone, Copy, Debug)]
struct D {
    v: f64,
    g: [f64; MAXP],
}

impl D {
    fn c(v: f64) -> D {
        D { v, g: [0.0; MAXP] }
    }
    fn var(v: f64, i: usize) -> D {
        let mut g = [0.0; MAXP];
        g[i] = 1.0;
        D { v, g }
    }
    fn chain(self, f: f64, df: f64) -> D {
        D {
            v: f,
            g: self.g.map(|a| a * df),
        }
    }
    fn exp(self) -> D {
        let e = self.v.exp();
        self.chain(e, e)
    }
    fn ln(self) -> D {
        self.chain(self.v.ln(), 1.0 / self.v)
    }
    fn sin(self) -> D {
        self.chain(self.v.sin(), self.v.cos())
    }
    fn cos(self) -> D {
        self.chain(self.v.cos(), -self.v.sin())
    }
    fn atan(self) -> D {
        self.chain(self.v.atan(), 1.0 / (1.0 + self.v * self.v))
    }
    fn powf(self, p: f64) -> D {
        self.chain(self.v.powf(p), p * self.v.powf(p - 1.0))
    }
    /// self^e with a dual exponent: exp(e ln self).
    fn powd(self, e: D) -> D {
        (e * self.ln()).exp()
    }
}

impl Add for D {
    type Output = D;
    fn add(self, o: D) -> D {
        let mut g = self.g;
        for (a, b) in g.iter_mut().zip(o.g) {
            *a += b;
        }
        D { v: self.v + o.v, g }
    }
}
impl Sub for D {
    type Output = D;
    fn sub(self, o: D) -> D {
        self + (-o)
    }
}
impl Neg for D {
    type Output = D;
    fn neg(self) -> D {
        D {
            v: -self.v,
            g: self.g.map(|a| -a),
        }
    }
}
impl Mul for D {
    type Output = D;
    fn mul(self, o: D) -> D {
        let mut g = [0.0; MAXP];
        for (i, gi) in g.iter_mut().enumerate() {
            *gi = self.g[i] * o.v + self.v * o.g[i];
        }
        D { v: self.v * o.v, g }
    }
}
impl Div for D {
    type Output = D;
    fn div(self, o: D) -> D {
        let mut g = [0.0; MAXP];
        for (i, gi) in g.iter_mut().enumerate() {
            *gi = (self.g[i] * o.v - self.v * o.g[i]) / (o.v * o.v);
        }
        D { v: self.v / o.v, g }
    }
}
impl Add<f64> for D {
    type Output = D;
    fn add(self, o: f64) -> D {
        self + D::c(o)
    }
}
impl Mul<f64> for D {
    type Output = D;
    fn mul(self, o: f64) -> D {
        D {
            v: self.v * o,
            g: self.g.map(|a| a * o),
        }
    }
}
impl Mul<D> for f64 {
    type Output = D;
    fn mul(self, o: D) -> D {
        o * self
    }
}
impl Add<D> for f64 {
    type Output = D;
    fn add(self, o: D) -> D {
        o + self
    }
}
impl Sub<D> for f64 {
    type Output = D;
    fn sub(self, o: D) -> D {
        D::c(self) - o
    }
}
impl Sub<f64> for D {
    type Output = D;
    fn sub(self, o: f64) -> D {
        self + (-o)
    }
}
impl Div<D> for f64 {
    type Output = D;
    fn div(self, o: D) -> D {
        D::c(self) / o
    }
}

type Model = fn(&[D], &[f64]) -> D;

fn model(name: &str) -> Model {
    use std::f64::consts::PI;
    match name {
        "Misra1a" | "BoxBOD" => |b, x| b[0] * (1.0 - (-(b[1] * x[0])).exp()),
        "Chwirut1" | "Chwirut2" => |b, x| (-(b[0] * x[0])).exp() / (b[1] + b[2] * x[0]),
        "DanWood" => |b, x| b[0] * D::c(x[0]).powd(b[1]),
        "Misra1b" => |b, x| b[0] * (1.0 - (1.0 + b[1] * x[0] * 0.5).powf(-2.0)),
        "Misra1c" => |b, x| b[0] * (1.0 - (1.0 + 2.0 * b[1] * x[0]).powf(-0.5)),
        "Misra1d" => |b, x| b[0] * b[1] * x[0] / (1.0 + b[1] * x[0]),
        "Gauss1" | "Gauss2" | "Gauss3" => |b, x| {
            let t1 = D::c(x[0]) - b[3];
            let t2 = D::c(x[0]) - b[6];
            b[0] * (-(b[1] * x[0])).exp()
                + b[2] * (-(t1 * t1) / (b[4] * b[4])).exp()
                + b[5] * (-(t2 * t2) / (b[7] * b[7])).exp()
        },
        "Lanczos1" | "Lanczos2" | "Lanczos3" => |b, x| {
            b[0] * (-(b[1] * x[0])).exp()
                + b[2] * (-(b[3] * x[0])).exp()
                + b[4] * (-(b[5] * x[0])).exp()
        },
        "Kirby2" => |b, x| {
            let x = x[0];
            (b[0] + b[1] * x + b[2] * (x * x)) / (1.0 + b[3] * x + b[4] * (x * x))
        },
        "Hahn1" | "Thurber" => |b, x| {
            let x = x[0];
            (b[0] + b[1] * x + b[2] * (x * x) + b[3] * (x * x * x))
                / (1.0 + b[4] * x + b[5] * (x * x) + b[6] * (x * x * x))
        },
        "Nelson" => |b, x| b[0] - b[1] * x[0] * (-(b[2] * x[1])).exp(),
        "MGH17" => |b, x| b[0] + b[1] * (-(b[3] * x[0])).exp() + b[2] * (-(b[4] * x[0])).exp(),
        "MGH09" => |b, x| {
            let x = x[0];
            b[0] * (x * x + b[1] * x) / (x * x + b[2] * x + b[3])
        },
        "MGH10" => |b, x| b[0] * (b[1] / (b[2] + x[0])).exp(),
        "Eckerle4" => |b, x| {
            let t = (D::c(x[0]) - b[2]) / b[1];
            (b[0] / b[1]) * (t * t * -0.5).exp()
        },
        "Rat42" => |b, x| b[0] / (1.0 + (b[1] - b[2] * x[0]).exp()),
        "Rat43" => |b, x| b[0] / (1.0 + (b[1] - b[2] * x[0]).exp()).powd(1.0 / b[3]),
        "Bennett5" => |b, x| b[0] * (b[1] + x[0]).powd(-1.0 / b[2]),
        "ENSO" => |b, x| {
            let x = x[0];
            let w = 2.0 * PI * x;
            b[0] + b[1] * (w / 12.0).cos()
                + b[2] * (w / 12.0).sin()
                + b[4] * (w / b[3]).cos()
                + b[5] * (w / b[3]).sin()
                + b[7] * (w / b[6]).cos()
                + b[8] * (w / b[6]).sin()
        },
        "Roszman1" => |b, x| b[0] - b[1] * x[0] - (b[2] / (x[0] - b[3])).atan() * (1.0 / PI),
        _ => panic!("no model for {name}"),
    }
}

struct Problem {
    name: String,
    starts: [Vec<f64>; 2],
    certified: Vec<f64>,
    rss: f64,
    /// Rows of (y, x...) with y first, as in the files.
    data: Vec<Vec<f64>>,
}

fn parse(name: &str, text: &str) -> Problem {
    let mut starts = [Vec::new(), Vec::new()];
    let mut certified = Vec::new();
    let mut rss = f64::NAN;
    let mut data = Vec::new();
    let mut in_data = false;
    for (lineno, line) in text.lines().enumerate() {
        let t = line.trim();
        if in_data {
            if t.is_empty() {
                continue;
            }
            let row: Vec<f64> = t
                .split_whitespace()
                .map(|w| {
                    w.parse()
                        .unwrap_or_else(|_| panic!("{name}:{}: bad number {w:?}", lineno + 1))
                })
                .collect();
            data.push(row);
            continue;
        }
        if let Some(rest) = t.strip_prefix("Residual Sum of Squares:") {
            rss = rest.trim().parse().unwrap();
        } else if t.starts_with("Data:") && t[5..].trim_start().starts_with('y') {
            in_data = true;
        } else if t.starts_with('b') && t.contains('=') {
            let (lhs, rhs) = t.split_once('=').unwrap();
            if lhs.trim()[1..].parse::<usize>().is_ok() {
                let v: Vec<f64> = rhs.split_whitespace().map(|w| w.parse().unwrap()).collect();
                assert_eq!(
                    v.len(),
                    4,
                    "{name}:{}: want start1 start2 cert sd",
                    lineno + 1
                );
                starts[0].push(v[0]);
                starts[1].push(v[1]);
                certified.push(v[2]);
            }
        }
    }
    assert!(
        !data.is_empty() && !certified.is_empty() && rss.is_finite(),
        "{name}: parse"
    );
    Problem {
        name: name.to_string(),
        starts,
        certified,
        rss,
        data,
    }
}

struct Nls<'a> {
    p: &'a Problem,
    f: Model,
}

impl Residuals for Nls<'_> {
    fn params(&self) -> usize {
        self.p.certified.len()
    }
    fn for_each(&self, x: &[f64], row: &mut dyn FnMut(f64, &[f64])) {
        let n = self.params();
        let b: Vec<D> = (0..n).map(|i| D::var(x[i], i)).collect();
        for r in &self.p.data {
            let y = if self.p.name == "Nelson" {
                r[0].ln()
            } else {
                r[0]
            };
            let m = (self.f)(&b, &r[1..]);
            // residual = model − y, gradient = ∂model/∂b.
            row(m.v - y, &m.g[..n]);
        }
    }
}

fn lre(est: f64, cert: f64) -> f64 {
    let rel = if cert == 0.0 {
        est.abs()
    } else {
        ((est - cert) / cert).abs()
    };
    if rel == 0.0 {
        LRE_CAP
    } else {
        (-rel.log10()).clamp(0.0, LRE_CAP)
    }
}

#[test]
fn nist_strd_all_27_from_both_starts() {
    let dir = crate::util::shared_data().join("nist-strd");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| {
            let p = e.ok()?.path();
            (p.extension()? == "dat").then(|| p.file_stem()?.to_str().map(String::from))?
        })
        .collect();
    names.sort();
    assert_eq!(
        names.len(),
        27,
        "want all 27 StRD problems in {}",
        dir.display()
    );
    let opts = LmOptions {
        max_iterations: 20_000,
        ftol: 1e-15,
        xtol: 1e-15,
        gtol: 1e-15,
        ..LmOptions::default()
    };
    let mut regressions = Vec::new();
    let mut unexpected_passes = Vec::new();
    println!(
        "{:<9} {:>5} {:>8} {:>16} {:>16} {:>6} {:>14}",
        "problem", "start", "LRE_min", "RSS", "RSS certified", "iters", "termination"
    );
    for name in &names {
        let text = std::fs::read_to_string(dir.join(format!("{name}.dat"))).unwrap();
        let p = parse(name, &text);
        let f = model(name);
        for s in 0..2 {
            let prob = Nls { p: &p, f };
            let r = minimize(&prob, &p.starts[s], &opts);
            let l =
                r.x.iter()
                    .zip(&p.certified)
                    .map(|(&e, &c)| lre(e, c))
                    .fold(LRE_CAP, f64::min);
            println!(
                "{:<9} {:>5} {:>8.2} {:>16.10e} {:>16.10e} {:>6} {:>14?}",
                name,
                s + 1,
                l,
                r.cost,
                p.rss,
                r.iterations,
                r.termination
            );
            let expected_fail = EXPECTED_FAILURES
                .iter()
                .any(|&(n, st, _)| n == name && st == s + 1);
            if l < LRE_MIN && !expected_fail {
                regressions.push(format!("{name} start {}: LRE {l:.2}", s + 1));
            }
            if l >= LRE_MIN {
                let rss_lre = lre(r.cost, p.rss);
                let excepted = RSS_EXCEPTIONS.iter().any(|&(n, _)| n == name);
                if rss_lre < RSS_DIGITS && !excepted {
                    regressions.push(format!(
                        "{name} start {}: RSS {:.10e} vs certified {:.10e} (LRE {rss_lre:.2})",
                        s + 1,
                        r.cost,
                        p.rss
                    ));
                }
                if rss_lre >= RSS_DIGITS && excepted {
                    unexpected_passes.push(format!("{name} start {} (RSS)", s + 1));
                }
            }
            if l >= LRE_MIN && expected_fail {
                unexpected_passes.push(format!("{name} start {}", s + 1));
            }
        }
    }
    if !unexpected_passes.is_empty() {
        println!("now reached (move off EXPECTED_FAILURES): {unexpected_passes:?}");
    }
    assert!(regressions.is_empty(), "not reached: {regressions:?}");
}

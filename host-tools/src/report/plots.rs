//! The page's charts, drawn by `plotters` as SVG text: the browser lays out the labels, so
//! nothing here needs a font (plotters' naive metrics only place them).
//!
//! Every function takes plain numbers and returns one SVG document; nothing reads files.

use std::ops::Range;

use anyhow::anyhow;
use plotters::prelude::*;

/// Categorical colours for lights (Tableau 10), cycled: light `k` has the same colour in
/// every chart and on its card in the page.
const LIGHTS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Light `k`'s colour.
pub fn light_colour(k: usize) -> RGBColor {
    LIGHTS[k % LIGHTS.len()]
}

/// `#rrggbb` of a colour.
pub fn hex(c: RGBColor) -> String {
    format!("#{:02x}{:02x}{:02x}", c.0, c.1, c.2)
}

const GRID: RGBColor = RGBColor(236, 236, 236);
const GRID_BOLD: RGBColor = RGBColor(214, 214, 214);
const AXIS: RGBColor = RGBColor(110, 110, 110);
const INK: RGBColor = RGBColor(40, 40, 40);
const FONT: &str = "sans-serif";

fn draw_err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing a chart: {e}")
}

/// A range padded by `pad` of its length (or by 1 when it is empty).
/// Draws a chart's legend as every chart here has it: `position`, labels at `size` px, on a
/// translucent white box with the bold grid's border.
fn legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
    size: u32,
) -> anyhow::Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: CoordTranslate,
{
    chart
        .configure_series_labels()
        .position(position)
        .label_font((FONT, size))
        .background_style(WHITE.mix(0.9))
        .border_style(GRID_BOLD)
        .draw()
        .map_err(draw_err)
}

fn padded(lo: f64, hi: f64, pad: f64) -> Range<f64> {
    let d = if hi > lo { (hi - lo) * pad } else { 1.0 };
    (lo - d)..(hi + d)
}

fn percent(v: &f64) -> String {
    let p = 100.0 * v;
    if p == 0.0 {
        "0".into()
    } else if p >= 10.0 {
        format!("{p:.0}%")
    } else if p >= 1.0 {
        format!("{p:.1}%")
    } else if p >= 0.1 {
        format!("{p:.2}%")
    } else {
        format!("{p:.3}%")
    }
}

/// A fraction as a percentage to two significant digits.
fn percent_2(v: f64) -> String {
    let p = 100.0 * v;
    if !(p > 0.0) {
        return "0".into();
    }
    let digits = (1 - p.log10().floor() as i32).max(0) as usize;
    format!("{p:.digits$}%")
}

/// The camera response: `g = ln exposure` against the code, one line per channel.
pub fn response(rows: &[(f64, [f64; 3])]) -> anyhow::Result<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (560, 340)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let (lo, hi) = rows
            .iter()
            .flat_map(|(_, g)| g.iter().copied())
            .filter(|g| g.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), g| {
                (a.min(g), b.max(g))
            });
        let xmax = rows.iter().map(|r| r.0).fold(1.0, f64::max);
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..xmax, padded(lo, hi, 0.05))
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .light_line_style(GRID)
            .bold_line_style(GRID_BOLD)
            .axis_style(AXIS)
            .label_style((FONT, 13))
            .x_desc("pixel code")
            .y_desc("g = ln exposure (g(mid) = 0)")
            .draw()
            .map_err(draw_err)?;
        // Widest first: channels that coincide still show, layered.
        for (c, (name, colour, width)) in [
            ("R", RGBColor(214, 39, 40), 5),
            ("G", RGBColor(44, 160, 44), 3),
            ("B", RGBColor(31, 119, 180), 1),
        ]
        .into_iter()
        .enumerate()
        {
            chart
                .draw_series(LineSeries::new(
                    rows.iter()
                        .filter(|r| r.1[c].is_finite())
                        .map(|r| (r.0, r.1[c])),
                    colour.stroke_width(width),
                ))
                .map_err(draw_err)?
                .label(name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(width))
                });
        }
        legend(&mut chart, SeriesLabelPosition::LowerRight, 13)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

/// One update of the fit, for [`convergence`].
#[derive(Debug, Clone, PartialEq)]
pub struct Update<'a> {
    /// The position that made it.
    pub light: usize,
    /// `incremental` or `batch`.
    pub kind: &'a str,
    /// Relative RMSE after the start and after each alternation.
    pub convergence: &'a [f64],
}

/// The objective (as relative RMSE, log scale) after the start (0) and each alternation,
/// one line per update, coloured by the light that made it; batch updates dashed.
pub fn convergence(updates: &[Update<'_>]) -> anyhow::Result<String> {
    let values = || {
        updates
            .iter()
            .flat_map(|u| u.convergence.iter().copied())
            .filter(|v| v.is_finite() && *v > 0.0)
    };
    let lo = values().fold(f64::INFINITY, f64::min);
    let hi = values().fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo <= hi { (lo, hi) } else { (1e-3, 1.0) };
    let n = updates
        .iter()
        .map(|u| u.convergence.len())
        .max()
        .unwrap_or(1)
        .max(2);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (560, 340)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            // The y axis is log10 of the value, labelled with the value: evenly spaced ticks
            // however narrow the range (plotters' log axis labels powers of ten only).
            .build_cartesian_2d(
                -0.2..(n as f64 - 0.8),
                (lo / 1.25).log10()..(hi * 1.25).log10(),
            )
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .light_line_style(GRID)
            .bold_line_style(GRID_BOLD)
            .axis_style(AXIS)
            .label_style((FONT, 13))
            .x_labels(n.min(12))
            .x_label_formatter(&|x| {
                if x.fract().abs() < 1e-9 && *x >= 0.0 {
                    format!("{x:.0}")
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&|y| percent_2(10f64.powf(*y)))
            .y_labels(8)
            .x_desc("alternation (0 = initialisation or warm start)")
            .y_desc("relative RMSE")
            .draw()
            .map_err(draw_err)?;
        for u in updates {
            let colour = light_colour(u.light);
            let pts: Vec<(f64, f64)> = u
                .convergence
                .iter()
                .enumerate()
                .filter(|(_, v)| v.is_finite() && **v > 0.0)
                .map(|(i, &v)| (i as f64, v.log10()))
                .collect();
            let style = colour.stroke_width(2);
            let label = format!("light {} ({})", u.light, u.kind);
            let series = if u.kind == "batch" {
                chart
                    .draw_series(DashedLineSeries::new(pts.clone(), 6, 4, style))
                    .map_err(draw_err)?
            } else {
                chart
                    .draw_series(LineSeries::new(pts.clone(), style))
                    .map_err(draw_err)?
            };
            series.label(label).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
            });
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                .map_err(draw_err)?;
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

/// One light's errors, for [`per_light`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LightErrors {
    /// The final estimate's relative RMSE on this light (`residuals.json`).
    pub fitted: Option<f64>,
    /// The relative RMSE of the estimate from the lights before it, predicting it before
    /// it was fitted (`fit-history.json`).
    pub held_out: Option<f64>,
    /// The fit's relative RMSE over lights 0..=k right after it took light k in (the last
    /// value of that update's convergence).
    pub after_update: Option<f64>,
}

/// Per light: the final relative RMSE and the held-out one as bars, the in-sample error
/// after each update as a line, the overall final error and (from `fit --holdout`) the
/// held-out lights' error as horizontal lines.
pub fn per_light(
    lights: &[LightErrors],
    overall: Option<f64>,
    holdout: Option<f64>,
) -> anyhow::Result<String> {
    let n = lights.len().max(1);
    let hi = lights
        .iter()
        .flat_map(|l| [l.fitted, l.held_out, l.after_update])
        .chain([overall, holdout])
        .flatten()
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let hi = if hi > 0.0 { hi * 1.15 } else { 0.01 };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (560, 340)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.6..(n as f64 - 0.4), 0.0..hi)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .light_line_style(GRID)
            .bold_line_style(GRID_BOLD)
            .axis_style(AXIS)
            .label_style((FONT, 13))
            .disable_x_mesh()
            .x_labels(n.min(20) + 1)
            .x_label_formatter(&|x| {
                if x.fract().abs() < 1e-9 && *x >= 0.0 {
                    format!("{x:.0}")
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&percent)
            .x_desc("light")
            .y_desc("relative RMSE")
            .draw()
            .map_err(draw_err)?;
        let fitted = RGBColor(70, 110, 160);
        let held = RGBColor(230, 150, 60);
        let w = 0.36;
        let bars = |pick: fn(&LightErrors) -> Option<f64>, x0: f64, colour: RGBColor| {
            lights
                .iter()
                .enumerate()
                .filter_map(move |(k, l)| pick(l).filter(|v| v.is_finite()).map(|v| (k, v)))
                .map(move |(k, v)| {
                    let x = k as f64 + x0;
                    Rectangle::new([(x, 0.0), (x + w, v)], colour.filled())
                })
                .collect::<Vec<_>>()
        };
        chart
            .draw_series(bars(|l| l.fitted, -w, fitted))
            .map_err(draw_err)?
            .label("final fit, on this light (residuals.json)")
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], fitted.filled()));
        chart
            .draw_series(bars(|l| l.held_out, 0.0, held))
            .map_err(draw_err)?
            .label("held out: lights before it predicting it")
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], held.filled()));
        let after: Vec<(f64, f64)> = lights
            .iter()
            .enumerate()
            .filter_map(|(k, l)| l.after_update.map(|v| (k as f64, v)))
            .collect();
        if !after.is_empty() {
            chart
                .draw_series(LineSeries::new(after.clone(), INK.stroke_width(2)))
                .map_err(draw_err)?
                .label("in-sample after taking the light in")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], INK.stroke_width(2)));
            chart
                .draw_series(after.iter().map(|&p| Circle::new(p, 3, INK.filled())))
                .map_err(draw_err)?;
        }
        let span = (-0.6, n as f64 - 0.4);
        for (value, colour, label) in [
            (overall, RGBColor(70, 110, 160), "final fit, all lights"),
            (
                holdout,
                RGBColor(200, 40, 40),
                "held-out lights (fit --holdout)",
            ),
        ] {
            if let Some(v) = value.filter(|v| v.is_finite()) {
                chart
                    .draw_series(DashedLineSeries::new(
                        vec![(span.0, v), (span.1, v)],
                        6,
                        4,
                        colour.stroke_width(1),
                    ))
                    .map_err(draw_err)?
                    .label(label)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(1))
                    });
            }
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight, 12)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

/// A horizontal colour bar for `map` over `[min, max]`, with ticks and a label.
pub fn colour_bar(
    map: &dyn ColorMap<RGBColor, f64>,
    min: f64,
    max: f64,
    label: &str,
) -> anyhow::Result<String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (460, 78)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let mut chart = ChartBuilder::on(&root)
            .margin_left(16)
            .margin_right(24)
            .margin_top(6)
            .x_label_area_size(44)
            .build_cartesian_2d(min..max, 0.0..1.0)
            .map_err(draw_err)?;
        let steps = 128;
        let d = (max - min) / steps as f64;
        chart
            .draw_series((0..steps).map(|i| {
                let a = min + i as f64 * d;
                let c = map.get_color_normalized(a + d / 2.0, min, max);
                Rectangle::new([(a, 0.0), (a + d, 1.0)], c.filled())
            }))
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .disable_y_axis()
            .axis_style(AXIS)
            .label_style((FONT, 12))
            .x_labels(7)
            .x_label_formatter(&|v| format!("{v:.3}"))
            .x_desc(label)
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

/// Where things were, for [`lights`]: every position in the *scene frame* (the capture
/// camera's axes, x right, y up, z toward the camera, the origin at the target's centre).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Layout {
    /// `mm` or `px`.
    pub units: String,
    /// The target's radius.
    pub target_radius: f64,
    /// The calibration balls: centre, radius.
    pub balls: Vec<([f64; 3], f64)>,
    /// The gray card: centre, unit normal.
    pub card: Option<([f64; 3], [f64; 3])>,
    /// The recovered lights: position (point lights) or unit direction (distant lights).
    pub lights: Vec<LightMark>,
    /// The true light positions (synthetic truth), if known.
    pub truth: Vec<[f64; 3]>,
    /// The camera, if it is at a finite place (pinhole).
    pub camera: Option<[f64; 3]>,
}

/// A recovered light as [`lights`] draws it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LightMark {
    /// A point light at this position.
    Point([f64; 3]),
    /// A distant light from this unit direction.
    Distant([f64; 3]),
}

/// The three projections of [`lights`]: (title, horizontal axis, vertical axis, their
/// names).
const VIEWS: [(&str, usize, usize, &str, &str); 3] = [
    ("front: as the camera sees it", 0, 1, "x", "y"),
    ("top: from above", 0, 2, "x", "z (toward the camera)"),
    ("side: from the right", 2, 1, "z (toward the camera)", "y"),
];

/// The lights around the sphere in three projections (front, top, side) at one scale:
/// the target and the balls as circles to scale, the card as its centre and normal, the
/// camera as a triangle (at the border, pointing to it, when it is far beyond the lights),
/// each light as a numbered dot in its colour with a line from the target, true positions
/// as rings.
pub fn lights(l: &Layout) -> anyhow::Result<String> {
    // Distant lights have no place: drawn at 4 target radii along their direction.
    let shown: Vec<[f64; 3]> = l
        .lights
        .iter()
        .map(|m| match *m {
            LightMark::Point(p) => p,
            LightMark::Distant(d) => d.map(|x| x * 4.0 * l.target_radius),
        })
        .collect();
    let norm = |p: &[f64; 3]| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    // Everything drawn, as (centre, radius).
    let mut things: Vec<([f64; 3], f64)> = vec![([0.0; 3], l.target_radius)];
    things.extend(shown.iter().chain(&l.truth).map(|p| (*p, 0.0)));
    things.extend(l.balls.iter().copied());
    let reach = things.iter().map(|(c, r)| norm(c) + r).fold(0.0, f64::max);
    let card = l
        .card
        .map(|(c, n)| (c, [0, 1, 2].map(|i| c[i] + n[i] * 0.12 * reach)));
    if let Some((c, tip)) = card {
        things.extend([(c, 0.0), (tip, 0.0)]);
    }
    // The camera joins the picture if that does not shrink the rest too much.
    let camera_inside = l.camera.filter(|c| norm(c) <= 1.6 * reach);
    if let Some(c) = camera_inside {
        things.push((c, 0.0));
    }
    // One scale for the three views: the side of the largest bounding box (padded), each
    // view centred on its own box.
    let boxes: Vec<[f64; 4]> = VIEWS
        .iter()
        .map(|&(_, a, b, _, _)| {
            things.iter().fold(
                [
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                ],
                |m, (c, r)| {
                    [
                        m[0].min(c[a] - r),
                        m[1].max(c[a] + r),
                        m[2].min(c[b] - r),
                        m[3].max(c[b] + r),
                    ]
                },
            )
        })
        .collect();
    let side = boxes
        .iter()
        .map(|m| (m[1] - m[0]).max(m[3] - m[2]))
        .fold(0.0, f64::max)
        * 1.18
        + 1e-9;
    // A square plotting area: the panel's width less the margins and the y labels, and as
    // much height plus the x labels, the margins and the title.
    let (panel, head) = (372u32, 26u32);
    let (m_left, m_right, m_top, m_bottom, xlab, ylab) = (4u32, 14u32, 4u32, 4u32, 36u32, 50u32);
    let plot = panel - m_left - m_right - ylab;
    let height = head + m_top + plot + xlab + m_bottom;
    // Numbers beside the dots only while they stay readable.
    let numbered = shown.len() <= 16;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (3 * panel, height)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let panels = root.split_evenly((1, 3));
        for ((area, &(title, a, b, xa, ya)), m) in panels.iter().zip(&VIEWS).zip(&boxes) {
            let (top, body) = area.split_vertically(head);
            top.draw(&Text::new(
                title,
                (54, 6),
                (FONT, 14).into_font().color(&INK),
            ))
            .map_err(draw_err)?;
            let (ca, cb) = ((m[0] + m[1]) / 2.0, (m[2] + m[3]) / 2.0);
            let xr = (ca - side / 2.0)..(ca + side / 2.0);
            let yr = (cb - side / 2.0)..(cb + side / 2.0);
            // Square plotting area: equal label areas, equal ranges.
            let mut chart = ChartBuilder::on(&body)
                .margin_left(m_left)
                .margin_right(m_right)
                .margin_top(m_top)
                .margin_bottom(m_bottom)
                .x_label_area_size(xlab)
                .y_label_area_size(ylab)
                .build_cartesian_2d(xr.clone(), yr.clone())
                .map_err(draw_err)?;
            chart
                .configure_mesh()
                .light_line_style(GRID)
                .bold_line_style(GRID_BOLD)
                .axis_style(AXIS)
                .label_style((FONT, 11))
                .x_labels(5)
                .y_labels(5)
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .x_desc(format!("{xa}, {}", l.units))
                .y_desc(format!("{ya}, {}", l.units))
                .axis_desc_style((FONT, 12))
                .draw()
                .map_err(draw_err)?;
            let proj = |p: &[f64; 3]| (p[a], p[b]);
            let circle = |c: &[f64; 3], r: f64| -> Vec<(f64, f64)> {
                (0..=64)
                    .map(|i| {
                        let t = i as f64 / 64.0 * std::f64::consts::TAU;
                        (c[a] + r * t.cos(), c[b] + r * t.sin())
                    })
                    .collect()
            };
            // Lines from the target to each light first, under everything else.
            chart
                .draw_series(shown.iter().enumerate().map(|(k, p)| {
                    PathElement::new(vec![(0.0, 0.0), proj(p)], light_colour(k).mix(0.45))
                }))
                .map_err(draw_err)?;
            chart
                .draw_series([Polygon::new(
                    circle(&[0.0; 3], l.target_radius),
                    RGBColor(205, 170, 120).filled(),
                )])
                .map_err(draw_err)?;
            chart
                .draw_series(
                    l.balls
                        .iter()
                        .map(|(c, r)| Polygon::new(circle(c, *r), RGBColor(60, 170, 90).filled())),
                )
                .map_err(draw_err)?;
            if let Some((c, tip)) = &card {
                chart
                    .draw_series([PathElement::new(
                        vec![proj(c), proj(tip)],
                        RGBColor(90, 90, 90).stroke_width(2),
                    )])
                    .map_err(draw_err)?;
                chart
                    .draw_series([EmptyElement::at(proj(c))
                        + Rectangle::new([(-5, -5), (5, 5)], RGBColor(150, 150, 150).filled())
                        + Text::new("card", (7, 2), (FONT, 11).into_font().color(&INK))])
                    .map_err(draw_err)?;
            }
            if let Some(cam) = l.camera {
                let (x, y) = proj(&cam);
                let r = (x * x + y * y).sqrt();
                // Seen along its own axis (the front view), the camera is behind the viewer.
                if r > l.target_radius {
                    let inset = |v: f64, r: &Range<f64>| {
                        let d = 0.05 * (r.end - r.start);
                        v.clamp(r.start + d, r.end - d)
                    };
                    let (px, py) = (inset(x, &xr), inset(y, &yr));
                    let label = if camera_inside.is_some() {
                        "camera".to_string()
                    } else {
                        format!("camera, {:.0} {} off the plot", norm(&cam), l.units)
                    };
                    // The label away from the border the marker sits on: left of it on
                    // the right border, right of it on the left one, else below it.
                    let off = (px - (xr.start + xr.end) / 2.0) / side;
                    let at = if off > 0.3 {
                        (-160, 10)
                    } else if off < -0.3 {
                        (10, 10)
                    } else {
                        (-70, 10)
                    };
                    chart
                        .draw_series([EmptyElement::at((px, py))
                            + TriangleMarker::new((0, 0), 7, INK.filled())
                            + Text::new(label, at, (FONT, 11).into_font().color(&INK))])
                        .map_err(draw_err)?;
                }
            }
            chart
                .draw_series(
                    l.truth
                        .iter()
                        .map(|p| Circle::new(proj(p), 8, INK.stroke_width(1))),
                )
                .map_err(draw_err)?;
            chart
                .draw_series(shown.iter().enumerate().map(|(k, p)| {
                    EmptyElement::at(proj(p))
                        + Circle::new((0, 0), 5, light_colour(k).filled())
                        + Text::new(
                            if numbered {
                                k.to_string()
                            } else {
                                String::new()
                            },
                            (6, -14),
                            (FONT, 12).into_font().color(&light_colour(k)),
                        )
                }))
                .map_err(draw_err)?;
        }
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each chart is one SVG document that holds what it was given.
    #[test]
    fn percentages_keep_two_significant_digits() {
        assert_eq!(percent_2(0.1), "10%");
        assert_eq!(percent_2(0.0158), "1.6%");
        assert_eq!(percent_2(0.0063), "0.63%");
        assert_eq!(percent_2(0.9), "90%");
        assert_eq!(percent_2(0.0), "0");
    }

    #[test]
    fn charts_are_svg_documents_with_their_labels() {
        let svg = response(&[(0.0, [-3.0, -3.1, -3.2]), (255.0, [1.0, 1.1, 1.2])]).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("pixel code"));

        let c = [0.5, 0.01, 0.008];
        let svg = convergence(&[Update {
            light: 3,
            kind: "batch",
            convergence: &c,
        }])
        .unwrap();
        assert!(svg.contains("light 3 (batch)"), "legend");

        let svg = per_light(
            &[LightErrors {
                fitted: Some(0.007),
                held_out: Some(0.05),
                after_update: Some(0.006),
            }],
            Some(0.007),
            Some(0.02),
        )
        .unwrap();
        assert!(svg.contains("fit --holdout"));

        let svg = colour_bar(&crate::report::images::diverging(), -2.0, 2.0, "pred − obs").unwrap();
        assert!(svg.contains("pred − obs"));
        assert!(svg.matches("<rect").count() >= 128, "the gradient's steps");

        let svg = lights(&Layout {
            units: "mm".into(),
            target_radius: 40.0,
            balls: vec![([100.0, 60.0, -20.0], 20.0)],
            card: Some(([95.0, -65.0, 80.0], [0.0, 0.0, 1.0])),
            lights: vec![LightMark::Point([-650.0, 270.0, 370.0])],
            truth: vec![[-651.0, 273.0, 376.0]],
            camera: Some([0.0, 0.0, 1500.0]),
        })
        .unwrap();
        for s in [
            "front",
            "top",
            "side",
            "card",
            "camera, 1500 mm off the plot",
        ] {
            assert!(svg.contains(s), "no {s:?}");
        }
    }
}

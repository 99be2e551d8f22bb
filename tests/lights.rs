//! Issue 3: lights and geometry on real data (psm-spheres chrome, DiLiGenT ball) and on
//! scenes rendered here.
use crate::util::{shared_data, spherefit_bin};
use spherefit_host::photometric;

/// Angle in degrees between two vectors.
fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let na = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    let nb = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
    let c = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / (na * nb);
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

/// DiLiGenT ball: the issue's bound on the mean angular error of the normals found from
/// the images alone, inside the benchmark's mask.
const TOL_DILIGENT_MEAN_NORMAL_DEG: f64 = 1.0;

#[test]
fn diligent_ball_sphere_from_images_alone() {
    let dir = shared_data().join("diligent-ball");
    let mut set = photometric::load(&dir).unwrap();
    let truth_mask = set.mask.take().expect("diligent-ball has mask.png");
    let geo = photometric::geometry(&set).unwrap();
    let raw = std::fs::read(dir.join("Normal_gt_f32le_512x612x3.raw")).unwrap();
    let (w, h) = (612usize, 512usize);
    assert_eq!((geo.width as usize, geo.height as usize), (w, h));
    assert_eq!(raw.len(), w * h * 3 * 4);
    let gt = |i: usize, k: usize| {
        let o = (i * 3 + k) * 4;
        f32::from_le_bytes([raw[o], raw[o + 1], raw[o + 2], raw[o + 3]]) as f64
    };
    let (mut sum, mut n, mut missing) = (0.0, 0usize, 0usize);
    for (i, _) in truth_mask.iter().enumerate().filter(|(_, m)| **m) {
        let t = [gt(i, 0), gt(i, 1), gt(i, 2)];
        match geo.normals[i] {
            Some(nrm) => {
                sum += angle_deg(nrm, t);
                n += 1;
            }
            None => missing += 1,
        }
    }
    let mean = sum / n as f64;
    eprintln!(
        "diligent-ball: circle ({:.3}, {:.3}) r {:.3}; mean normal error {mean:.3} deg over {n} px, {missing} mask px off the sphere",
        geo.circle.cx, geo.circle.cy, geo.circle.r
    );
    assert!(
        missing * 100 < truth_mask.iter().filter(|m| **m).count(),
        "{missing} mask px missed"
    );
    assert!(
        mean <= TOL_DILIGENT_MEAN_NORMAL_DEG,
        "mean normal error {mean:.3} deg"
    );
}

/// psm-spheres chrome: `lights.txt` is itself only good to about 10 degrees (data README),
/// so that is the bound per light.
const TOL_CHROME_DIRECTION_DEG: f64 = 10.0;

fn chrome_truth() -> Vec<[f64; 3]> {
    let text = std::fs::read_to_string(shared_data().join("psm-spheres/lights.txt")).unwrap();
    let mut it = text.split_whitespace().map(|s| s.parse::<f64>().unwrap());
    let n = it.next().unwrap() as usize;
    (0..n)
        .map(|_| [it.next().unwrap(), it.next().unwrap(), it.next().unwrap()])
        .collect()
}

#[test]
fn chrome_ball_directions_via_cli() {
    let dir = shared_data().join("psm-spheres/chrome");
    let out = tempfile::tempdir().unwrap();
    let json = out.path().join("lights.json");
    let images: Vec<_> = (0..12)
        .map(|i| dir.join(format!("chrome.{i}.png")))
        .collect();
    let status = std::process::Command::new(spherefit_bin())
        .arg("lights")
        .arg("--mask")
        .arg(dir.join("chrome.mask.png"))
        .arg("--out")
        .arg(&json)
        .args(&images)
        .status()
        .unwrap();
    assert!(status.success());
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let lights = v["lights"].as_array().unwrap();
    let truth = chrome_truth();
    assert_eq!(lights.len(), truth.len());
    let mut worst: f64 = 0.0;
    for (i, (l, t)) in lights.iter().zip(&truth).enumerate() {
        let d: Vec<f64> = l["direction"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert!(l["position"].is_null() && l["intensity"].is_null());
        let a = angle_deg([d[0], d[1], d[2]], *t);
        eprintln!("chrome light {i}: {a:.2} deg from lights.txt");
        worst = worst.max(a);
    }
    eprintln!("chrome: worst {worst:.2} deg");
    assert!(
        worst <= TOL_CHROME_DIRECTION_DEG,
        "worst light {worst:.2} deg"
    );
}

#[test]
fn lights_cli_rejects_bad_input() {
    let out = tempfile::tempdir().unwrap();
    let missing = out.path().join("nope.png");
    let o = std::process::Command::new(spherefit_bin())
        .args(["lights", "--mask"])
        .arg(&missing)
        .arg("--out")
        .arg(out.path().join("l.json"))
        .arg(&missing)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("nope.png") && !err.contains("panicked"),
        "{err}"
    );
}

// ---------------------------------------------------------------------------------------
// Synthetic scene: pinhole camera with a ~200 mm lens (36 mm sensor), a target sphere,
// three shiny balls, an 18 % gray card, one near point light with 1/r² fall-off. Rendered
// noise-free with 4×4 supersampling per pixel, so edges are anti-aliased like a real lens.

use spherefit::geometry::{
    find_circles, fit_circle, sphere_from_circle, Camera, Circle, DetectParams, Intrinsics, Sphere,
};
use spherefit::lights::{card_radiance, highlight_peak_on, light_from_balls, light_intensity};
use spherefit::HdrImage;

/// Light position: the issue's bound, as a fraction of the light's distance from the balls.
const TOL_LIGHT_POSITION_FRACTION: f64 = 0.005;
/// Light intensity: the issue's bound, relative per channel.
const TOL_INTENSITY_FRACTION: f64 = 0.01;
/// Sphere image centre: the issue's bound (pixels).
const TOL_CENTRE_PX: f64 = 0.1;
/// Sphere image radius: the issue's bound (pixels).
const TOL_RADIUS_PX: f64 = 0.2;

fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn unit(a: [f64; 3]) -> [f64; 3] {
    let n = dot3(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}
fn len3(a: [f64; 3]) -> f64 {
    dot3(a, a).sqrt()
}

struct Scene {
    cam: Camera,
    width: u32,
    height: u32,
    target: Sphere,
    balls: [Sphere; 3],
    /// Card: centre, unit normal, half size (mm), in-plane axes.
    card_center: [f64; 3],
    card_normal: [f64; 3],
    card_half: f64,
    light: [f64; 3],
    intensity: [f64; 3],
}

fn scene() -> Scene {
    let (width, height) = (1600u32, 1200u32);
    let fx = 200.0 / 36.0 * width as f64; // 200 mm lens on a 36 mm wide sensor
    Scene {
        cam: Camera::Pinhole(Intrinsics {
            fx,
            fy: fx,
            cx: 801.3,
            cy: 598.7,
            // Mild barrel distortion, as a calibrated long lens has.
            dist: [-0.08, 0.3, 2e-4, -1e-4, 0.0],
        }),
        width,
        height,
        target: Sphere {
            center: [3.0, 2.0, -2000.0],
            radius: 40.0,
        },
        balls: [
            Sphere {
                center: [-130.0, 85.0, -2010.0],
                radius: 20.0,
            },
            Sphere {
                center: [131.0, 83.0, -1990.0],
                radius: 20.0,
            },
            Sphere {
                center: [2.0, -100.0, -1960.0],
                radius: 20.0,
            },
        ],
        card_center: [-120.0, -90.0, -2000.0],
        card_normal: [0.0, 0.0, 1.0],
        card_half: 25.0,
        light: [400.0, 500.0, -800.0],
        intensity: [3.0e6, 2.5e6, 2.0e6],
    }
}

/// Ray/sphere: nearest positive t.
fn hit_sphere(o: [f64; 3], d: [f64; 3], s: &Sphere) -> Option<f64> {
    let oc = sub3(o, s.center);
    let b = dot3(oc, d);
    let c = dot3(oc, oc) - s.radius * s.radius;
    let disc = b * b - c;
    (disc >= 0.0).then(|| -b - disc.sqrt()).filter(|t| *t > 0.0)
}

/// Radiance along one ray (relative units), ambient term so every object shows its outline.
fn shade(sc: &Scene, o: [f64; 3], d: [f64; 3]) -> [f64; 3] {
    const AMBIENT: f64 = 0.01;
    let mut best: Option<(f64, usize)> = None;
    let objs = [&sc.target, &sc.balls[0], &sc.balls[1], &sc.balls[2]];
    for (k, s) in objs.iter().enumerate() {
        if let Some(t) = hit_sphere(o, d, s) {
            if best.is_none_or(|b| t < b.0) {
                best = Some((t, k));
            }
        }
    }
    // Card plane.
    let denom = dot3(d, sc.card_normal);
    if denom.abs() > 1e-12 {
        let t = dot3(sub3(sc.card_center, o), sc.card_normal) / denom;
        let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
        let q = sub3(p, sc.card_center);
        if t > 0.0
            && q[0].abs() <= sc.card_half
            && q[1].abs() <= sc.card_half
            && best.is_none_or(|b| t < b.0)
        {
            best = Some((t, usize::MAX));
        }
    }
    let Some((t, k)) = best else { return [0.0; 3] };
    let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
    let to_l = sub3(sc.light, p);
    let r2 = dot3(to_l, to_l);
    let l = unit(to_l);
    let v = [-d[0], -d[1], -d[2]];
    let (n, rho_d, rho_s): ([f64; 3], [f64; 3], f64) = if k == usize::MAX {
        (sc.card_normal, [0.18; 3], 0.0)
    } else if k == 0 {
        (unit(sub3(p, objs[0].center)), [0.5, 0.4, 0.3], 0.0)
    } else {
        (unit(sub3(p, objs[k].center)), [0.05, 0.3, 0.05], 0.3)
    };
    let cos_i = dot3(n, l).max(0.0);
    let cos_r = dot3(n, v).max(1e-6);
    let mut spec = 0.0;
    if rho_s > 0.0 && cos_i > 0.0 {
        const BETA: f64 = 0.02;
        let h = unit([l[0] + v[0], l[1] + v[1], l[2] + v[2]]);
        let cd = dot3(n, h).min(1.0);
        let tan2 = (1.0 - cd * cd) / (cd * cd);
        spec = rho_s * (-tan2 / (BETA * BETA)).exp()
            / (4.0 * std::f64::consts::PI * BETA * BETA * (cos_i * cos_r).sqrt());
    }
    let mut out = [0.0; 3];
    for c in 0..3 {
        let f = rho_d[c] / std::f64::consts::PI + spec;
        out[c] = sc.intensity[c] / r2 * f * cos_i + AMBIENT * rho_d[c];
    }
    out
}

fn render(sc: &Scene) -> HdrImage {
    const SS: usize = 4;
    let mut img = HdrImage::new(sc.width, sc.height);
    for y in 0..sc.height {
        for x in 0..sc.width {
            let mut acc = [0.0f64; 3];
            for sy in 0..SS {
                for sx in 0..SS {
                    let px = x as f64 + (sx as f64 + 0.5) / SS as f64;
                    let py = y as f64 + (sy as f64 + 0.5) / SS as f64;
                    let (o, d) = sc.cam.ray(px, py);
                    let c = shade(sc, o, d);
                    for k in 0..3 {
                        acc[k] += c[k] / (SS * SS) as f64;
                    }
                }
            }
            let i = (y * sc.width + x) as usize;
            img.rgb[i] = acc.map(|v| v as f32);
            img.valid[i] = true;
        }
    }
    img
}

/// The circle best fitting the exact image outline of sphere `s` (its tangent cone,
/// projected): what a perfect detector would report.
fn true_circle(cam: &Camera, s: &Sphere) -> Circle {
    let c = unit(s.center);
    let sin_a = s.radius / len3(s.center);
    let cos_a = (1.0 - sin_a * sin_a).sqrt();
    let u = unit([c[1], -c[0], 0.0]);
    let v = [
        c[1] * u[2] - c[2] * u[1],
        c[2] * u[0] - c[0] * u[2],
        c[0] * u[1] - c[1] * u[0],
    ];
    let pts: Vec<[f64; 2]> = (0..360)
        .map(|i| {
            let t = (i as f64).to_radians();
            let d: Vec<f64> = (0..3)
                .map(|k| c[k] * cos_a + sin_a * (u[k] * t.cos() + v[k] * t.sin()))
                .collect();
            cam.project([d[0] * 1000.0, d[1] * 1000.0, d[2] * 1000.0])
                .unwrap()
        })
        .collect();
    fit_circle(&pts).unwrap()
}

#[test]
fn synthetic_rig_spheres_light_position_and_intensity() {
    let sc = scene();
    let img = render(&sc);
    let found = find_circles(&img, &DetectParams::default());
    assert_eq!(
        found.len(),
        4,
        "target + 3 balls (card rejected): {found:?}"
    );
    // Match each true sphere to the nearest detection.
    let truth: Vec<&Sphere> = std::iter::once(&sc.target).chain(sc.balls.iter()).collect();
    let mut circles = Vec::new();
    for (k, s) in truth.iter().enumerate() {
        let tc = true_circle(&sc.cam, s);
        let d = found
            .iter()
            .min_by(|a, b| {
                let da = (a.circle.cx - tc.cx).hypot(a.circle.cy - tc.cy);
                let db = (b.circle.cx - tc.cx).hypot(b.circle.cy - tc.cy);
                da.total_cmp(&db)
            })
            .unwrap()
            .circle;
        let ce = (d.cx - tc.cx).hypot(d.cy - tc.cy);
        let re = (d.r - tc.r).abs();
        eprintln!(
            "synthetic sphere {k}: centre error {ce:.4} px, radius error {re:.4} px (r {:.2})",
            tc.r
        );
        assert!(ce <= TOL_CENTRE_PX, "sphere {k} centre {ce}");
        assert!(re <= TOL_RADIUS_PX, "sphere {k} radius {re}");
        circles.push(d);
    }
    // Balls in 3D from their circles and the known physical radius.
    let balls: Vec<Sphere> = (0..3)
        .map(|k| sphere_from_circle(&sc.cam, &circles[k + 1], sc.balls[k].radius))
        .collect();
    for (k, b) in balls.iter().enumerate() {
        eprintln!(
            "synthetic ball {k}: 3D centre error {:.3} mm",
            len3(sub3(b.center, sc.balls[k].center))
        );
    }
    let peaks: Vec<[f64; 2]> = (0..3)
        .map(|k| highlight_peak_on(&img, &circles[k + 1], k).unwrap())
        .collect();
    let light = light_from_balls(&sc.cam, &balls, &peaks).unwrap();
    let pos = light.position.unwrap();
    let centroid: Vec<f64> = (0..3)
        .map(|k| sc.balls.iter().map(|b| b.center[k]).sum::<f64>() / 3.0)
        .collect();
    let dist = len3(sub3(sc.light, [centroid[0], centroid[1], centroid[2]]));
    let perr = len3(sub3(pos, sc.light)) / dist;
    eprintln!(
        "synthetic light: position {pos:.2?} vs {:?}, error {:.4}% of {dist:.0} mm, ray residual {:.3} mm",
        sc.light,
        perr * 100.0,
        light.residual.unwrap()
    );
    assert!(perr <= TOL_LIGHT_POSITION_FRACTION, "position error {perr}");
    // Gray card: the central half of its image (pose known from the rig), radiance minus
    // the ambient term the renderer adds (a dark frame would remove it on the rig).
    let cc = sc.cam.project(sc.card_center).unwrap();
    let half_px = sc.card_half * 0.5 / -sc.card_center[2]
        * match sc.cam {
            Camera::Pinhole(k) => k.fx,
            _ => 1.0,
        };
    let rect = [
        (cc[0] - half_px) as u32,
        (cc[1] - half_px) as u32,
        (cc[0] + half_px) as u32,
        (cc[1] + half_px) as u32,
    ];
    let mut rad = card_radiance(&img, rect).unwrap();
    for r in rad.iter_mut() {
        *r -= 0.01 * 0.18;
    }
    let (o, d) = sc.cam.ray(
        (rect[0] + rect[2]) as f64 / 2.0,
        (rect[1] + rect[3]) as f64 / 2.0,
    );
    let t = dot3(sub3(sc.card_center, o), sc.card_normal) / dot3(d, sc.card_normal);
    let card_point = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
    let got = light_intensity(&light, rad, card_point, sc.card_normal).unwrap();
    for (c, (g, want)) in got.iter().zip(sc.intensity).enumerate() {
        let e = (g / want - 1.0).abs();
        eprintln!(
            "synthetic intensity channel {c}: {:.4e} vs {:.4e}, error {:.3}%",
            g,
            want,
            e * 100.0
        );
        assert!(
            e <= TOL_INTENSITY_FRACTION,
            "intensity channel {c} error {e}"
        );
    }
    // Same frame with the highlights clipped (an HDR merge marks them invalid): the peaks
    // become centroids of the clipped blobs, and the position must still hold.
    const CLIP: f32 = 10.0;
    let mut clipped = img.clone();
    let mut n_clipped = 0;
    for (c, v) in clipped.rgb.iter_mut().zip(clipped.valid.iter_mut()) {
        if c.iter().any(|&x| x > CLIP) {
            *c = [0.0; 3];
            *v = false;
            n_clipped += 1;
        }
    }
    let peaks_c: Vec<[f64; 2]> = (0..3)
        .map(|k| highlight_peak_on(&clipped, &circles[k + 1], k).unwrap())
        .collect();
    let light_c = light_from_balls(&sc.cam, &balls, &peaks_c).unwrap();
    let perr_c = len3(sub3(light_c.position.unwrap(), sc.light)) / dist;
    eprintln!(
        "synthetic clipped highlights ({n_clipped} px): position error {:.4}%, ray residual {:.3} mm",
        perr_c * 100.0,
        light_c.residual.unwrap()
    );
    assert!(
        perr_c <= TOL_LIGHT_POSITION_FRACTION,
        "clipped position error {perr_c}"
    );
}

/// Writes a 16-bit RGB PNG.
fn write_png16(path: &std::path::Path, w: u32, h: u32, rgb: &[[u16; 3]]) {
    let f = std::fs::File::create(path).unwrap();
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Sixteen);
    let mut wr = enc.write_header().unwrap();
    let bytes: Vec<u8> = rgb
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_be_bytes()))
        .collect();
    wr.write_image_data(&bytes).unwrap();
}

/// A tiny DiLiGenT-layout set: a Lambertian sphere (orthographic, 4×4 supersampled) under
/// three lights. Returns the true circle.
fn write_tiny_set(dir: &std::path::Path) -> Circle {
    let (w, h) = (96u32, 80u32);
    let c = Circle {
        cx: 47.6,
        cy: 41.2,
        r: 27.3,
    };
    let lights = [[0.0, 0.0, 1.0], [0.5, 0.3, 0.81], [-0.4, -0.2, 0.894]];
    let mut names = String::new();
    let mut dirs = String::new();
    for (k, l) in lights.iter().enumerate() {
        let l = unit(*l);
        let mut img = vec![[0u16; 3]; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let nx = (x as f64 + (sx as f64 + 0.5) / 4.0 - c.cx) / c.r;
                        let ny = -(y as f64 + (sy as f64 + 0.5) / 4.0 - c.cy) / c.r;
                        let q = 1.0 - nx * nx - ny * ny;
                        if q >= 0.0 {
                            acc += 0.02 + dot3([nx, ny, q.sqrt()], l).max(0.0);
                        }
                    }
                }
                let v = (acc / 16.0 * 50000.0) as u16;
                img[(y * w + x) as usize] = [v, v, v];
            }
        }
        let name = format!("{:03}.png", k + 1);
        write_png16(&dir.join(&name), w, h, &img);
        names += &format!("{name}\n");
        dirs += &format!("{} {} {}\n", l[0], l[1], l[2]);
    }
    std::fs::write(dir.join("filenames.txt"), names).unwrap();
    std::fs::write(dir.join("light_directions.txt"), dirs).unwrap();
    std::fs::write(dir.join("light_intensities.txt"), "1 1 1\n1 1 1\n1 1 1\n").unwrap();
    c
}

#[test]
fn photometric_geometry_writes_json_and_exr() {
    let tmp = tempfile::tempdir().unwrap();
    let truth = write_tiny_set(tmp.path());
    let set = photometric::load(tmp.path()).unwrap();
    assert!(set.mask.is_none());
    let geo = photometric::geometry(&set).unwrap();
    let (ce, re) = (
        (geo.circle.cx - truth.cx).hypot(geo.circle.cy - truth.cy),
        (geo.circle.r - truth.r).abs(),
    );
    eprintln!("tiny photometric set: centre error {ce:.4} px, radius error {re:.4} px");
    assert!(
        ce <= TOL_CENTRE_PX && re <= TOL_RADIUS_PX,
        "{:?} vs {truth:?}",
        geo.circle
    );
    let out = tmp.path().join("out");
    photometric::write_geometry(&out, &geo).unwrap();
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("geometry.json")).unwrap()).unwrap();
    assert!((j["radius"].as_f64().unwrap() - geo.circle.r).abs() < 1e-9);
    assert!((j["center"][0].as_f64().unwrap() - geo.circle.cx).abs() < 1e-9);
    // Read the EXR back: channels X, Y, Z equal the normals (f32), zero off the sphere.
    use exr::prelude::*;
    let img = read()
        .no_deep_data()
        .largest_resolution_level()
        .specific_channels()
        .required("X")
        .required("Y")
        .required("Z")
        .collect_pixels(
            |res, _| vec![[0f32; 3]; res.width() * res.height()],
            |v: &mut Vec<[f32; 3]>, p, (x, y, z): (f32, f32, f32)| {
                v[p.y() * 96 + p.x()] = [x, y, z]
            },
        )
        .first_valid_layer()
        .all_attributes()
        .from_file(out.join("normals.exr"))
        .unwrap();
    let px = &img.layer_data.channel_data.pixels;
    for (i, n) in geo.normals.iter().enumerate() {
        let want = n.map(|v| v.map(|c| c as f32)).unwrap_or([0.0; 3]);
        assert_eq!(px[i], want, "pixel {i}");
    }
}

#[test]
fn photometric_load_names_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    write_tiny_set(tmp.path());
    std::fs::write(
        tmp.path().join("light_directions.txt"),
        "0 0 1\n0.5 0.3 x\n0 0 1\n",
    )
    .unwrap();
    let e = format!("{:#}", photometric::load(tmp.path()).unwrap_err());
    assert!(
        e.contains("light_directions.txt:2") && e.contains("field 3"),
        "{e}"
    );
    std::fs::write(tmp.path().join("light_directions.txt"), "0 0 1\n0 0 1\n").unwrap();
    let e = format!("{:#}", photometric::load(tmp.path()).unwrap_err());
    assert!(e.contains("2 rows for 3 images"), "{e}");
}

// ---------------------------------------------------------------------------------------
// The lead's synthetic recordings (`spherefit synth`): the light calibration on the
// renderer's noiseless HDR truth (`truth/hdr`), against its truth geometry and lights,
// through the pipeline's own steps (ball circles with dim limbs dropped, balls placed from
// their limb points, highlights by the lobe fit). Through `spherefit replay`'s 8-bit merge
// the same is measured end to end by tests/accuracy.rs.

/// Light positions on the `marble` preset at 1280×960: the issue's 0.5 % (measured on the
/// noiseless truth: 0.05–0.12 %, 7 lights).
const TOL_RECORDING_POSITION_FRACTION: f64 = 0.005;
/// Ball image circles (against the truth outline ellipse's centre and mean semi-axis): the
/// issue's bounds.
const TOL_RECORDING_CENTRE_PX: f64 = 0.1;
const TOL_RECORDING_RADIUS_PX: f64 = 0.2;

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    [
        v[0].as_f64().unwrap(),
        v[1].as_f64().unwrap(),
        v[2].as_f64().unwrap(),
    ]
}

#[test]
fn synth_recording_light_positions() {
    use spherefit::geometry::{sphere_from_outline, DIM_LIMB_FRACTION};
    use spherefit::lights::highlight_on_sphere;
    use spherefit_board::storage::imageio::read_hdr_exr;
    let tmp = tempfile::tempdir().unwrap();
    let (scene, rec) = (tmp.path().join("scene.toml"), tmp.path().join("rec"));
    // The accuracy scene (tests/accuracy.rs): at the preset's 640×480 the balls are 48 px.
    std::fs::write(
        &scene,
        "preset = \"marble\"\n[camera]\nwidth = 1280\nheight = 960\n",
    )
    .unwrap();
    let o = std::process::Command::new(spherefit_bin())
        .args(["synth".as_ref(), "--scene".as_ref(), scene.as_os_str()])
        .args(["--out".as_ref(), rec.as_os_str()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(rec.join("manifest.json")).unwrap()).unwrap();
    let k = &manifest["header"]["intrinsics"];
    let cam = Camera::Pinhole(Intrinsics {
        fx: k["fx"].as_f64().unwrap(),
        fy: k["fy"].as_f64().unwrap(),
        cx: k["cx"].as_f64().unwrap(),
        cy: k["cy"].as_f64().unwrap(),
        dist: [0.0; 5],
    });
    let ball_r = manifest["header"]["geometry"]["ball_radius_mm"]
        .as_f64()
        .unwrap();
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(rec.join("truth/lights.json")).unwrap()).unwrap();
    let geo: serde_json::Value =
        serde_json::from_slice(&std::fs::read(rec.join("truth/geometry.json")).unwrap()).unwrap();
    let truth_lights = truth["lights"].as_array().unwrap();
    let hdrs: Vec<HdrImage> = (0..truth_lights.len())
        .map(|i| read_hdr_exr(&rec.join(format!("truth/hdr/light-{i:02}.exr"))).unwrap())
        .collect();
    // Detection on the maximum over the lights, built as the pipeline builds it: valid
    // pixels keep their brightest value, never-valid ones stay 0.
    let mut max = HdrImage::new(hdrs[0].width, hdrs[0].height);
    max.valid.fill(true);
    for h in &hdrs {
        for i in 0..h.pixels() {
            if h.valid[i] {
                for c in 0..3 {
                    max.rgb[i][c] = max.rgb[i][c].max(h.rgb[i][c]);
                }
            }
        }
    }
    let found = find_circles(
        &max,
        &DetectParams {
            dim_limb_fraction: DIM_LIMB_FRACTION,
            ..DetectParams::default()
        },
    );
    let true_balls = geo["balls"].as_array().unwrap();
    let mut ball_circles = Vec::new();
    let mut balls = Vec::new();
    for (b, tb) in true_balls.iter().enumerate() {
        let tc = &tb["image_circle"];
        let (tx, ty, tr) = (
            tc["cx"].as_f64().unwrap(),
            tc["cy"].as_f64().unwrap(),
            tc["r"].as_f64().unwrap(),
        );
        let d = found
            .iter()
            .min_by(|a, c| {
                (a.circle.cx - tx)
                    .hypot(a.circle.cy - ty)
                    .total_cmp(&(c.circle.cx - tx).hypot(c.circle.cy - ty))
            })
            .unwrap();
        let (ce, re) = ((d.circle.cx - tx).hypot(d.circle.cy - ty), d.circle.r - tr);
        let s = sphere_from_outline(&cam, &d.edges, ball_r).unwrap();
        let de = len3(sub3(s.center, vec3(&tb["centre_mm"])));
        eprintln!(
            "recording ball {b}: centre error {ce:.3} px, radius error {re:.3} px, \
             placed {de:.3} mm from its centre"
        );
        assert!(
            ce <= TOL_RECORDING_CENTRE_PX && re.abs() <= TOL_RECORDING_RADIUS_PX,
            "ball {b}"
        );
        ball_circles.push(d.circle);
        balls.push(s);
    }
    let centroid: [f64; 3] = std::array::from_fn(|k| {
        true_balls
            .iter()
            .map(|b| vec3(&b["centre_mm"])[k])
            .sum::<f64>()
            / true_balls.len() as f64
    });
    let mut worst: f64 = 0.0;
    for (i, (h, t)) in hdrs.iter().zip(truth_lights).enumerate() {
        let peaks: Vec<[f64; 2]> = ball_circles
            .iter()
            .zip(&balls)
            .enumerate()
            .map(|(b, (c, s))| highlight_on_sphere(h, &cam, c, s, b).unwrap())
            .collect();
        let l = light_from_balls(&cam, &balls, &peaks).unwrap();
        let want = vec3(&t["position"]);
        let got = l.position.unwrap();
        let e = len3(sub3(got, want)) / len3(sub3(want, centroid));
        eprintln!(
            "recording light {i}: position error {:.3}% (residual {:.2} mm)",
            e * 100.0,
            l.residual.unwrap()
        );
        worst = worst.max(e);
    }
    eprintln!(
        "recording: worst light position error {:.3}%",
        worst * 100.0
    );
    assert!(worst <= TOL_RECORDING_POSITION_FRACTION, "worst {worst}");
}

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

/// DiLiGenT ball: the bound on the mean angular error of the normals found from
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
    for i in 0..w * h {
        if !truth_mask[i] {
            continue;
        }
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
    assert!(missing * 100 < truth_mask.iter().filter(|m| **m).count(), "{missing} mask px missed");
    assert!(mean <= TOL_DILIGENT_MEAN_NORMAL_DEG, "mean normal error {mean:.3} deg");
}

#[test]
fn zz_debug_diligent() {
    let dir = shared_data().join("diligent-ball");
    let set = photometric::load(&dir).unwrap();
    let m = set.mask.clone().unwrap();
    let pts = spherefit::geometry::mask_edge_points(&m, 612, 512);
    let c = spherefit::geometry::fit_circle(&pts).unwrap();
    eprintln!("mask circle {c:?}");
    let raw = std::fs::read(dir.join("Normal_gt_f32le_512x612x3.raw")).unwrap();
    let gt = |i: usize, k: usize| {
        let o = (i * 3 + k) * 4;
        f32::from_le_bytes([raw[o], raw[o + 1], raw[o + 2], raw[o + 3]]) as f64
    };
    // gt circle from normals: least squares nx = (x - cx)/r, ny = -(y-cy)/r
    let (mut sxx, mut sx, mut sn, mut sxn, mut cnt) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut syy, mut sy, mut sm, mut sym) = (0.0, 0.0, 0.0, 0.0);
    for i in 0..612 * 512 {
        if !m[i] { continue; }
        let x = (i % 612) as f64 + 0.5; let y = (i / 612) as f64 + 0.5;
        let nx = gt(i, 0); let ny = gt(i, 1);
        sxx += x * x; sx += x; sn += nx; sxn += x * nx; cnt += 1.0;
        syy += y * y; sy += y; sm += ny; sym += y * ny;
    }
    // nx = a x + b  -> a = 1/r, b = -cx/r
    let a = (cnt * sxn - sx * sn) / (cnt * sxx - sx * sx); let b = (sn - a * sx) / cnt;
    let a2 = (cnt * sym - sy * sm) / (cnt * syy - sy * sy); let b2 = (sm - a2 * sy) / cnt;
    eprintln!("gt normals: x: r {} cx {}; y: r {} cy {}", 1.0 / a, -b / a, 1.0 / a2, -b2 / a2);
    let g = photometric::normals_for(c, 612, 512);
    let (mut s, mut n) = (0.0, 0);
    for i in 0..612 * 512 { if m[i] { if let Some(v) = g.normals[i] { s += angle_deg(v, [gt(i,0),gt(i,1),gt(i,2)]); n += 1; } } }
    eprintln!("mask-circle normals err {}", s / n as f64);
    let max = photometric::max_image(&set).unwrap();
    let row = c.cy as usize;
    let prof: Vec<i32> = (200..420).step_by(3).map(|x| max.rgb[row * 612 + x][1] as i32).collect();
    eprintln!("row {row} profile {prof:?}");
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
    let images: Vec<_> = (0..12).map(|i| dir.join(format!("chrome.{i}.png"))).collect();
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
        let d: Vec<f64> = l["direction"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        assert!(l["position"].is_null() && l["intensity"].is_null());
        let a = angle_deg([d[0], d[1], d[2]], *t);
        eprintln!("chrome light {i}: {a:.2} deg from lights.txt");
        worst = worst.max(a);
    }
    eprintln!("chrome: worst {worst:.2} deg");
    assert!(worst <= TOL_CHROME_DIRECTION_DEG, "worst light {worst:.2} deg");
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
    assert!(err.contains("nope.png") && !err.contains("panicked"), "{err}");
}

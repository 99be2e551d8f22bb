//! Issue 3: lights and geometry on real data (psm-spheres chrome, DiLiGenT ball) and on
//! scenes rendered here.
use crate::util::issue3::{
    TOL_CENTRE_PX, TOL_INTENSITY_FRACTION, TOL_LIGHT_POSITION_FRACTION, TOL_RADIUS_PX,
};
use crate::util::{
    self, assert_near, circle_error, json_vec3, match_detection, read_json, rel_err, shared_data,
    spherefit, Dir,
};
use spherefit::geometry::{
    find_circles, sphere_from_circle, Camera, Circle, DetectParams, Intrinsics, Sphere,
};
use spherefit::lights::{card_radiance, highlight_peak_on, light_from_balls, light_intensity};
use spherefit::HdrImage;
use spherefit_board::storage::imageio::{self, LdrImage};
use spherefit_host::photometric;
use spherefit_testkit::synthetic::{
    dot, lambert_sphere_codes, len, sub, true_circle, unit, RigScene, AMBIENT, CARD_ALBEDO,
};

/// Angle in degrees between two vectors.
fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let c = dot(a, b) / (len(a) * len(b));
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
    let normals = util::diligent_ball_normals();
    let (w, h) = (612usize, 512usize);
    assert_eq!((geo.width as usize, geo.height as usize), (w, h));
    let (mut sum, mut n, mut missing) = (0.0, 0usize, 0usize);
    for (i, _) in truth_mask.iter().enumerate().filter(|(_, m)| **m) {
        let t = normals[i];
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
    let out = Dir::new();
    let json = out.join("lights.json");
    let images: Vec<_> = (0..12)
        .map(|i| dir.join(format!("chrome.{i}.png")))
        .collect();
    spherefit(["lights", "--mask"])
        .arg(dir.join("chrome.mask.png"))
        .arg("--out")
        .arg(&json)
        .args(&images)
        .ok();
    let v = read_json(&json);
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
    let out = Dir::new();
    let missing = out.join("nope.png");
    let o = spherefit(["lights", "--mask"])
        .arg(&missing)
        .arg("--out")
        .arg(out.join("l.json"))
        .arg(&missing)
        .fails();
    assert!(o.stderr.contains("nope.png"), "{o}");
}

// ---------------------------------------------------------------------------------------
// Synthetic scene ([`RigScene::lab`]): pinhole camera with a ~200 mm lens (36 mm sensor),
// a target sphere, three shiny balls, an 18 % gray card, one near point light with 1/r²
// fall-off. Rendered noise-free with 4×4 supersampling per pixel, so edges are
// anti-aliased like a real lens. Bounds: the issue's (`util::issue3`).

#[test]
fn synthetic_rig_spheres_light_position_and_intensity() {
    let sc = RigScene::lab();
    let img = sc.render();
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
        let (d, ce, re) = match_detection(&found, tc.cx, tc.cy, tc.r);
        let (d, re) = (d.circle, re.abs());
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
            len(sub(b.center, sc.balls[k].center))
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
    let dist = len(sub(sc.light, [centroid[0], centroid[1], centroid[2]]));
    let perr = len(sub(pos, sc.light)) / dist;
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
        *r -= AMBIENT * CARD_ALBEDO;
    }
    let (o, d) = sc.cam.ray(
        (rect[0] + rect[2]) as f64 / 2.0,
        (rect[1] + rect[3]) as f64 / 2.0,
    );
    let t = dot(sub(sc.card_center, o), sc.card_normal) / dot(d, sc.card_normal);
    let card_point = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
    let got = light_intensity(&light, rad, card_point, sc.card_normal).unwrap();
    for (c, (g, want)) in got.iter().zip(sc.intensity).enumerate() {
        let e = rel_err(*g, want);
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
    let perr_c = len(sub(light_c.position.unwrap(), sc.light)) / dist;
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
        let grey = lambert_sphere_codes(w, h, c, l);
        let name = format!("{:03}.png", k + 1);
        imageio::write_png(
            &dir.join(&name),
            &LdrImage {
                width: w,
                height: h,
                channels: 3,
                bit_depth: 16,
                data: grey.iter().flat_map(|&v| [v, v, v]).collect(),
            },
        )
        .unwrap();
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
    let tmp = Dir::new();
    let truth = write_tiny_set(tmp.path());
    let set = photometric::load(tmp.path()).unwrap();
    assert!(set.mask.is_none());
    let geo = photometric::geometry(&set).unwrap();
    let (ce, re) = circle_error(&geo.circle, truth.cx, truth.cy, truth.r);
    let re = re.abs();
    eprintln!("tiny photometric set: centre error {ce:.4} px, radius error {re:.4} px");
    assert!(
        ce <= TOL_CENTRE_PX && re <= TOL_RADIUS_PX,
        "{:?} vs {truth:?}",
        geo.circle
    );
    let out = tmp.path().join("out");
    photometric::write_geometry(&out, &geo).unwrap();
    let j = read_json(&out.join("geometry.json"));
    // JSON prints the f64 in full: the numbers round-trip.
    const TOL_JSON_PX: f64 = 1e-9;
    let field = |v: &serde_json::Value| v.as_f64().expect("a number");
    assert_near("radius", field(&j["radius"]), geo.circle.r, TOL_JSON_PX);
    assert_near(
        "centre x",
        field(&j["center"][0]),
        geo.circle.cx,
        TOL_JSON_PX,
    );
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
    let tmp = Dir::new();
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

// Bounds: the issue's (`util::issue3`); light positions on the `marble` preset at 1280×960
// measured 0.05–0.12 % on the noiseless truth (7 lights); ball image circles against the
// truth outline ellipse's centre and mean semi-axis.

#[test]
fn synth_recording_light_positions() {
    use spherefit::geometry::{sphere_from_outline, DIM_LIMB_FRACTION};
    use spherefit::lights::highlight_on_sphere;
    use spherefit_board::storage::imageio::read_hdr_exr;
    // The accuracy scene (tests/accuracy.rs): at the preset's 640×480 the balls are 48 px.
    let scene = "preset = \"marble\"\n[camera]\nwidth = 1280\nheight = 960\n";
    let (_dir, rec) = util::synth(scene, &[]);
    let manifest = read_json(&rec.join("manifest.json"));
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
    let truth = read_json(&rec.join("truth/lights.json"));
    let geo = read_json(&rec.join("truth/geometry.json"));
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
        let (d, ce, re) = match_detection(&found, tx, ty, tr);
        let s = sphere_from_outline(&cam, &d.edges, ball_r).unwrap();
        let de = len(sub(s.center, json_vec3(&tb["centre_mm"])));
        eprintln!(
            "recording ball {b}: centre error {ce:.3} px, radius error {re:.3} px, \
             placed {de:.3} mm from its centre"
        );
        assert!(ce <= TOL_CENTRE_PX && re.abs() <= TOL_RADIUS_PX, "ball {b}");
        ball_circles.push(d.circle);
        balls.push(s);
    }
    let centroid: [f64; 3] = std::array::from_fn(|k| {
        true_balls
            .iter()
            .map(|b| json_vec3(&b["centre_mm"])[k])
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
        let want = json_vec3(&t["position"]);
        let got = l.position.unwrap();
        let e = len(sub(got, want)) / len(sub(want, centroid));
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
    assert!(worst <= TOL_LIGHT_POSITION_FRACTION, "worst {worst}");
}

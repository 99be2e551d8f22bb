//! `spherefit synth`: determinism, truth consistency, clipping, the recording it writes, and
//! scene-file errors. Small images and few lights keep these quick.

use spherefit::rng::XorShift64;
use spherefit::ward::{Geometry, Ward};
use spherefit_board::device::{Arm, Camera, FrameData};
use spherefit_board::storage::imageio;
use spherefit_host::synth::ward::WardBrdf;
use spherefit_host::synth::{label, render, Preset, Rendered, Scene};
use spherefit_testkit::synthetic::unit;

use crate::util::issue3;
use crate::util::{self, json_vec3, match_detection, read_json, rel_err, spherefit, Dir};

/// The truth radiance and weights are stored as f32 (each rounded to 2⁻²⁴ relative), so an
/// f64 re-render from the files agrees to 2⁻²³ plus f64 rounding (measured 9.0e-8).
const TOL_RERENDER_REL: f64 = 1.2e-7;
/// The renderer's own Ward against the core's, and both against NumPy: the same formula
/// evaluated along different routes agrees to a few hundred ulps at worst.
const TOL_WARD_REL: f64 = 1e-12;
/// The weight convention: the 99.5th percentile is exactly 1 by construction (f32 storage).
const TOL_PERCENTILE: f64 = 1e-6;
/// The image outline's area against the count of target-labelled pixel centres: the count
/// of lattice points in an ellipse of ~50 px radius differs from its area by well under 1%.
const TOL_AREA_REL: f64 = 0.01;
/// Centroid of the labelled pixel centres against the outline's centre, px.
const TOL_CENTROID_PX: f64 = 0.05;

fn small(preset: Preset, w: u32, h: u32, lights: usize, exposures: usize) -> Scene {
    let mut s = Scene::preset(preset).with_size(w, h);
    s.set_light_count(lights);
    s.exposures.count = exposures;
    s
}

#[test]
fn same_seed_same_bytes_other_seed_other_noise() {
    let s = small(Preset::Stripes, 96, 72, 2, 2);
    let a = render(&s, 7);
    let b = render(&s, 7);
    let c = render(&s, 8);
    let mut differ = 0usize;
    for k in 0..2 {
        for j in 0..2 {
            assert_eq!(
                a.frames[k][j].1.data, b.frames[k][j].1.data,
                "light {k} exp {j}"
            );
            differ += a.frames[k][j]
                .1
                .data
                .iter()
                .zip(&c.frames[k][j].1.data)
                .filter(|(x, y)| x != y)
                .count();
        }
        // The noiseless truth does not depend on the noise seed.
        assert_eq!(a.radiance[k], c.radiance[k]);
    }
    // Read noise alone (σ = 0.5 code) changes a good share of the samples.
    assert!(differ > 1000, "only {differ} samples changed with the seed");
}

/// A random unit vector (uniform on the sphere).
fn random_unit(rng: &mut XorShift64) -> [f64; 3] {
    loop {
        let v = [0, 1, 2].map(|_| 2.0 * rng.next_f64() - 1.0);
        let r2 = v.iter().map(|x| x * x).sum::<f64>();
        if r2 > 1e-6 && r2 <= 1.0 {
            return v.map(|x| x / r2.sqrt());
        }
    }
}

/// The synth renderer's Ward (`spherefit_host::synth::ward`, written from the formula) and
/// the core's (`spherefit::ward`, what the fit uses) at 10⁴ random (n, l, v, α, ρ): the
/// same BRDF to [`TOL_WARD_REL`], and the same specular lobe wherever it is not negligible
/// (exp(−tan²δ/α²) ≥ e⁻⁵⁰); the same lit/seen decision everywhere.
#[test]
fn ward_of_the_renderer_matches_the_core() {
    use spherefit::ward::{Geometry, Ward};
    let mut rng = XorShift64::new(0x5EED_0F3A);
    let (mut compared, mut lobes, mut unlit) = (0usize, 0usize, 0usize);
    let (mut worst_f, mut worst_lobe) = (0.0f64, 0.0f64);
    while compared < 10_000 {
        let n = random_unit(&mut rng);
        let l = random_unit(&mut rng);
        let v = random_unit(&mut rng);
        let alpha = 0.02 + 0.48 * rng.next_f64();
        let rho_d = [0, 1, 2].map(|_| rng.next_f64());
        let rho_s = [0, 1, 2].map(|_| rng.next_f64());
        let ours = WardBrdf {
            rho_d,
            rho_s,
            alpha,
        };
        let core = Ward {
            rho_d,
            rho_s,
            beta: alpha,
        };
        let (Some(g), Some((f, cos_i))) = (Geometry::new(n, l, v), ours.eval(n, l, v)) else {
            assert_eq!(
                Geometry::new(n, l, v).is_some(),
                ours.eval(n, l, v).is_some(),
                "lit/seen decisions differ at n {n:?} l {l:?} v {v:?}"
            );
            unlit += 1;
            continue;
        };
        assert_eq!(cos_i, g.cos_i);
        let want = core.brdf(&g);
        for c in 0..3 {
            let e = rel_err(f[c], want[c]);
            worst_f = worst_f.max(e);
            assert!(
                e <= TOL_WARD_REL,
                "n {n:?} l {l:?} v {v:?} alpha {alpha}: BRDF {} vs core {} ({e:e})",
                f[c],
                want[c]
            );
        }
        // The lobe alone (ρd = 0, ρs = 1), where the diffuse term cannot hide it.
        let lobe_only = WardBrdf {
            rho_d: [0.0; 3],
            rho_s: [1.0; 3],
            alpha,
        };
        let (lobe, _) = lobe_only.eval(n, l, v).unwrap();
        let core_lobe = core.specular_lobe(&g);
        if g.tan2_delta / (alpha * alpha) <= 50.0 {
            let e = rel_err(lobe[0], core_lobe);
            worst_lobe = worst_lobe.max(e);
            assert!(
                e <= TOL_WARD_REL,
                "n {n:?} l {l:?} v {v:?} alpha {alpha}: lobe {} vs core {core_lobe} ({e:e})",
                lobe[0]
            );
            lobes += 1;
        }
        compared += 1;
    }
    eprintln!(
        "Ward, renderer vs core: {compared} lit configurations ({unlit} unlit or unseen agreed), \
         worst BRDF relative error {worst_f:.2e}; lobe compared at {lobes}, worst {worst_lobe:.2e}"
    );
    assert!(lobes >= 2_000, "only {lobes} lobes compared");
}

/// Both Wards against values NumPy computed from angles (`tests/data/reference/ward.py`,
/// its output `ward.csv` committed beside it): peak, oblique mirror, off-peak, sharp and
/// rough lobes, grazing light and view, tilted normals.
#[test]
fn ward_matches_numpy_reference_values() {
    use spherefit::ward::{Geometry, Ward};
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/data/reference/ward.csv"
    );
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut rows = 0;
    for (i, line) in text.lines().enumerate().skip(1) {
        let v: Vec<f64> = line
            .split(',')
            .map(|x| {
                x.parse()
                    .unwrap_or_else(|_| panic!("{path}:{}: `{x}` is not a number", i + 1))
            })
            .collect();
        assert_eq!(v.len(), 19, "{path}:{}", i + 1);
        let (n, l, vv) = ([v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]);
        let alpha = v[9];
        let (rho_d, rho_s, want) = (
            [v[10], v[11], v[12]],
            [v[13], v[14], v[15]],
            [v[16], v[17], v[18]],
        );
        let (ours, _) = WardBrdf {
            rho_d,
            rho_s,
            alpha,
        }
        .eval(n, l, vv)
        .unwrap_or_else(|| panic!("{path}:{}: not lit", i + 1));
        let core = Ward {
            rho_d,
            rho_s,
            beta: alpha,
        }
        .brdf(&Geometry::new(n, l, vv).unwrap());
        for c in 0..3 {
            for (who, got) in [("renderer", ours[c]), ("core", core[c])] {
                let e = rel_err(got, want[c]);
                assert!(
                    e <= TOL_WARD_REL,
                    "{path}:{} ch {c}: {who} {got} vs NumPy {} ({e:e})",
                    i + 1,
                    want[c]
                );
            }
        }
        rows += 1;
    }
    assert_eq!(rows, 8, "{path}");
}

/// Independent re-render of target pixels from the files in truth/ only.
#[test]
fn truth_files_re_render_the_noiseless_radiance() {
    let scene = "preset = \"marble\"\n[camera]\nwidth = 128\nheight = 96\n[light]\ncount = 3\n";
    let (_dir, out) = util::synth(scene, &["--exposures", "2"]);
    let truth = out.join("truth");
    let geo = read_json(&truth.join("geometry.json"));
    let lights = read_json(&truth.join("lights.json"));
    let mats = read_json(&truth.join("material.json"));
    let cam = &geo["camera"];
    let f = |k: &str| cam[k].as_f64().unwrap();
    let (fx, fy, cx, cy) = (f("fx"), f("fy"), f("cx"), f("cy"));
    let w = cam["width"].as_u64().unwrap() as usize;
    let c = json_vec3(&geo["target"]["centre_mm"]);
    let r = geo["target"]["radius_mm"].as_f64().unwrap();
    let materials: Vec<Ward> = mats["materials"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| Ward {
            rho_d: json_vec3(&m["rho_d"]),
            rho_s: json_vec3(&m["rho_s"]),
            beta: m["beta"].as_f64().unwrap(),
        })
        .collect();
    assert_eq!(materials.len(), 2);
    let (_, _, chans) = imageio::read_exr_channels(&truth.join("weights.exr")).unwrap();
    let ch = |n: &str| &chans.iter().find(|(name, _)| name == n).unwrap().1;
    let (m0, m1, valid) = (ch("m0"), ch("m1"), ch("valid"));
    let all = lights["lights"].as_array().unwrap();
    assert_eq!(all.len(), 3);
    let mut checked = 0;
    let mut worst = 0.0f64;
    for (k, l) in all.iter().enumerate() {
        let p = json_vec3(&l["position"]);
        let intensity = json_vec3(&l["intensity"]);
        let hdr = imageio::read_hdr_exr(&truth.join(format!("hdr/light-{k:02}.exr"))).unwrap();
        for idx in (0..valid.len()).filter(|&i| valid[i] > 0.5) {
            let (i, j) = ((idx % w) as f64 + 0.5, (idx / w) as f64 + 0.5);
            let d = unit([(i - cx) / fx, -(j - cy) / fy, -1.0]);
            // Ray-sphere, nearest root.
            let b = d[0] * c[0] + d[1] * c[1] + d[2] * c[2];
            let disc = b * b - (c[0] * c[0] + c[1] * c[1] + c[2] * c[2] - r * r);
            assert!(disc >= 0.0, "valid pixel {idx} misses the target");
            let t = b - disc.sqrt();
            let x = d.map(|v| v * t);
            let n = [0, 1, 2].map(|a| (x[a] - c[a]) / r);
            let to_l = [0, 1, 2].map(|a| p[a] - x[a]);
            let r2 = to_l.iter().map(|v| v * v).sum::<f64>();
            let lv = unit(to_l);
            let v = d.map(|v| -v);
            let expect = match Geometry::new(n, lv, v) {
                None => [0.0; 3],
                Some(g) => {
                    let e = intensity.map(|i| i / r2);
                    let a = materials[0].radiance(&g, e);
                    let bb = materials[1].radiance(&g, e);
                    [0, 1, 2].map(|q| m0[idx] as f64 * a[q] + m1[idx] as f64 * bb[q])
                }
            };
            let got = hdr.rgb[idx];
            assert!(hdr.valid[idx]);
            for q in 0..3 {
                let err = (got[q] as f64 - expect[q]).abs();
                let rel = err / expect[q].abs().max(1e-6);
                worst = worst.max(rel);
                assert!(
                    rel <= TOL_RERENDER_REL,
                    "light {k} pixel {idx} ch {q}: hdr {} re-render {}",
                    got[q],
                    expect[q]
                );
            }
            checked += 1;
        }
    }
    eprintln!("re-rendered {checked} target pixel-lights, worst relative error {worst:.2e}");
    assert!(checked > 3 * 1000, "{checked}");
}

/// The presets at 320×240 with all 7 lights and their 5 exposures: every target and card
/// pixel is unclipped in some exposure in every channel; each ball's specular peak is
/// clipped in all but the shortest (1/2000 s, there so that the targets' highlights are seen
/// below the shoulder); nothing but ball pixels is clipped everywhere; no cast shadows.
#[test]
fn clipping_only_at_the_ball_peaks() {
    for preset in [Preset::Stripes, Preset::Marble] {
        let s = small(preset, 320, 240, 7, 5);
        let r = render(&s, 3);
        assert_eq!(r.truth.cast_shadowed, 0, "{preset:?}");
        let t0 = s.exposure_times()[0];
        let mut ball_clipped = 0usize;
        let ball_px = r
            .truth
            .labels
            .iter()
            .filter(|&&l| l >= label::BALL0)
            .count();
        for (k, bracket) in r.frames.iter().enumerate() {
            let clipped_all =
                |idx: usize, c: usize| bracket.iter().all(|(_, img)| img.data[idx * 3 + c] == 255);
            for (idx, &lab) in r.truth.labels.iter().enumerate() {
                for c in 0..3 {
                    if !clipped_all(idx, c) {
                        continue;
                    }
                    assert!(
                        lab >= label::BALL0,
                        "{preset:?} light {k}: label {lab} pixel {idx} ch {c} clipped in all exposures"
                    );
                    // Only where the noiseless shortest exposure is itself at the shoulder.
                    let code = r
                        .truth
                        .response
                        .code(c, r.radiance[k].rgb[idx][c] as f64 * t0);
                    assert!(
                        code > 252.0,
                        "{preset:?} light {k} pixel {idx}: code {code}"
                    );
                    ball_clipped += 1;
                }
            }
            // The gray card is lit whole at every position (its radiance gives the intensity).
            let card_dark = (0..r.truth.labels.len())
                .filter(|&i| r.truth.labels[i] == label::CARD && r.radiance[k].rgb[i][1] <= 0.0)
                .count();
            assert_eq!(card_dark, 0, "{preset:?} light {k}");
            // Each ball's brightest pixel is clipped in all channels in every exposure but
            // the shortest.
            for b in 0..s.balls.len() as u8 {
                let peak = (0..r.truth.labels.len())
                    .filter(|&i| r.truth.labels[i] == label::BALL0 + b)
                    .max_by(|&i, &j| {
                        let li = r.radiance[k].rgb[i][1];
                        li.total_cmp(&r.radiance[k].rgb[j][1])
                    })
                    .unwrap();
                for c in 0..3 {
                    let codes: Vec<u16> = bracket
                        .iter()
                        .map(|(_, img)| img.data[peak * 3 + c])
                        .collect();
                    assert!(
                        codes[1..].iter().all(|&z| z == 255),
                        "{preset:?} light {k} ball {b} ch {c}: radiance {:?} codes {codes:?}",
                        r.radiance[k].rgb[peak]
                    );
                }
            }
        }
        let peak_of = |want: &dyn Fn(u8) -> bool| {
            r.radiance
                .iter()
                .flat_map(|img| img.rgb.iter().zip(&r.truth.labels))
                .filter(|(_, &l)| want(l))
                .map(|(p, _)| p[0].max(p[1]).max(p[2]))
                .fold(0.0f32, f32::max)
        };
        let sat = r.truth.response.ln_exposure(1, 254.5).exp() / t0;
        eprintln!(
            "{preset:?}: peak radiance target {:.2}, card {:.3}, balls {:.1}; saturation at {t0} s: {sat:.2}",
            peak_of(&|l| l == label::TARGET),
            peak_of(&|l| l == label::CARD),
            peak_of(&|l| l >= label::BALL0),
        );
        let frac = ball_clipped as f64 / (3 * 7 * ball_px) as f64;
        eprintln!(
            "{preset:?}: ball samples clipped in every exposure: {ball_clipped} ({:.3}%)",
            frac * 100.0
        );
        assert!(frac < 0.02, "{frac}");
    }
}

#[test]
fn weights_follow_the_percentile_convention_and_outline_matches() {
    for preset in [Preset::Stripes, Preset::Marble] {
        let s = small(preset, 320, 240, 7, 1);
        let r: Rendered = render(&s, 1);
        let t = &r.truth;
        assert_eq!(
            t.weight_scale,
            [1.0, 1.0],
            "{preset:?}: the presets need no rescaling"
        );
        // The truth pixels: target, not on the anti-aliased outline.
        let on: Vec<usize> = (0..t.labels.len())
            .filter(|&i| t.labels[i] == label::TARGET && !t.mixed[i])
            .collect();
        let centres = (0..t.labels.len())
            .filter(|&i| t.labels[i] == label::TARGET)
            .count();
        let mixed = centres - on.len();
        eprintln!("{preset:?}: {centres} target pixel centres, {mixed} on the outline");
        assert!(mixed > 0 && mixed < centres / 10, "{mixed} of {centres}");
        for m in 0..2 {
            let mut v: Vec<f64> = on.iter().map(|&i| t.weights[i][m] as f64).collect();
            v.sort_by(f64::total_cmp);
            let p = v[(0.995 * v.len() as f64).ceil() as usize - 1];
            assert!((p - 1.0).abs() <= TOL_PERCENTILE, "{preset:?} m{m}: {p}");
            let pure = v.iter().filter(|&&x| x == 1.0).count() as f64 / v.len() as f64;
            eprintln!("{preset:?} m{m}: pure fraction {:.3}", pure);
            assert!(pure > 0.05, "{preset:?} m{m}: pure fraction {pure}");
        }
        let shaded = on
            .iter()
            .filter(|&&i| t.weights[i][0] + t.weights[i][1] < 0.99)
            .count();
        assert!(
            shaded > on.len() / 10,
            "{preset:?}: shading lowers γ somewhere"
        );
        let never_lit = on.iter().filter(|&&i| t.lit[i] == 0).count();
        eprintln!(
            "{preset:?}: {never_lit} of {} truth pixels lit by no position",
            on.len()
        );
        assert!(on.iter().all(|&i| t.lit[i] as usize <= t.lights.len()));
        assert!(never_lit < on.len() / 5, "{never_lit}");
        for &i in &on {
            assert!(t.weights[i][0] + t.weights[i][1] <= 1.0 + 1e-6);
        }
        // The outline against the labelled pixel centres.
        let on: Vec<usize> = (0..t.labels.len())
            .filter(|&i| t.labels[i] == label::TARGET)
            .collect();
        let o = t.target.outline;
        let area = std::f64::consts::PI * o.semi_axes[0] * o.semi_axes[1];
        assert!(((on.len() as f64 - area) / area).abs() < TOL_AREA_REL);
        let w = s.camera.width as usize;
        let (mx, my) = on.iter().fold((0.0, 0.0), |(x, y), &i| {
            (x + (i % w) as f64 + 0.5, y + (i / w) as f64 + 0.5)
        });
        let n = on.len() as f64;
        assert!((mx / n - o.cx).abs() < TOL_CENTROID_PX && (my / n - o.cy).abs() < TOL_CENTROID_PX);
        // The light arc: 800 mm from the target, unit directions.
        for l in &t.lights {
            assert!((l.distance_mm - 800.0).abs() < 1e-9);
            let d = l.direction;
            assert!(((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - 1.0).abs() < 1e-12);
        }
        // response.csv's inverse against the forward curve.
        for z in 1..255 {
            let x = t.response.ln_exposure(1, z as f64).exp();
            assert!((t.response.code(1, x) - z as f64).abs() < 1e-9);
        }
    }
}

/// The CLI's recording replays through the board's reader, frame for frame equal to an
/// in-memory render of `truth/scene.toml`; a second run writes identical bytes.
#[test]
fn cli_writes_a_recording_replay_accepts() {
    let run = || {
        let scene = "[camera]\nwidth = 96\nheight = 72\n";
        util::synth(
            scene,
            &["--lights", "3", "--exposures", "3", "--seed", "11"],
        )
    };
    let (_dir_a, a) = run();
    let (_dir_b, b) = run();
    let scene = Scene::from_toml_file(&a.join("truth/scene.toml")).unwrap();
    assert_eq!(scene.seed, 11);
    let r = render(&scene, scene.seed);
    let (mut cam, mut arm, manifest) = spherefit_board::storage::replay::open(&a).unwrap();
    assert_eq!(manifest.positions.len(), 3);
    assert_eq!(manifest.header.exposures_s.len(), 3);
    arm.home().unwrap();
    let mut frames = 0;
    for (k, pos) in manifest.positions.iter().enumerate() {
        assert_eq!(pos.commanded, r.truth.lights[k].commanded_deg);
        arm.move_to(pos.commanded).unwrap();
        cam.begin_position(k, pos.commanded, None).unwrap();
        for (j, rec) in pos.frames.iter().enumerate() {
            let bytes_a = std::fs::read(a.join(&rec.file)).unwrap();
            let bytes_b = std::fs::read(b.join(&rec.file)).unwrap();
            assert_eq!(bytes_a, bytes_b, "{}", rec.file);
            cam.set_exposure(rec.exposure_requested_s).unwrap();
            cam.capture(&mut |f| {
                let FrameData::Ldr(v) = f.data else {
                    panic!("expected LDR frames")
                };
                assert_eq!(v.samples(), &r.frames[k][j].1.data[..], "light {k} exp {j}");
                frames += 1;
            })
            .unwrap();
        }
    }
    assert_eq!(frames, 9);
    // Refuses to overwrite.
    spherefit(["synth", "--scene", "stripes", "--out"])
        .arg(&a)
        .fails();
}

#[test]
fn bad_scene_files_name_the_file_and_field() {
    let dir = Dir::new();
    let cases = [
        (
            "unknown.toml",
            "[target]\nradius = 30.0\n",
            "radius",
            "line 2",
        ),
        (
            "range.toml",
            "preset = \"marble\"\n[exposures]\ncount = 2\nshortest_s = -1.0\n",
            "shortest_s",
            "line 4",
        ),
        (
            "type.toml",
            "[camera]\nwidth = \"wide\"\n",
            "width",
            "line 2",
        ),
        ("preset.toml", "preset = \"granite\"\n", "preset", "line 1"),
        (
            "cross.toml",
            "[light]\ncommanded_deg = []\n",
            "light.commanded_deg",
            "",
        ),
    ];
    for (name, text, field, line) in cases {
        let p = dir.write(name, text);
        let o = spherefit(["synth", "--scene"])
            .arg(&p)
            .arg("--out")
            .arg(dir.join("out"))
            .fails();
        let err = &o.stderr;
        assert!(err.contains(name) && err.contains(field), "{name}: {o}");
        assert!(err.contains(line), "{name}: {o}");
    }
    assert!(!dir.join("out").exists());
}

/// The scene-file example in docs/synth.md is the marble preset at 320×240 with seed 7:
/// the documented defaults are the code's.
#[test]
fn documented_scene_file_is_the_marble_preset() {
    let doc =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/synth.md")).unwrap();
    let start = doc.find("```toml\n").expect("a toml block") + 8;
    let len = doc[start..].find("```").unwrap();
    let parsed = Scene::from_toml_str(&doc[start..start + len], "docs/synth.md").unwrap();
    let mut want = Scene::preset(Preset::Marble).with_size(320, 240);
    want.seed = 7;
    want.preset = Some(Preset::Marble);
    assert_eq!(parsed, want);
}

/// Median relative error of the issue's HDR criterion, over pixels unclipped in some
/// exposure (noiseless radiance with G code in 10..=245 in at least one exposure).
const TOL_HDR_MEDIAN_REL: f64 = 0.01;

/// End to end: `spherefit replay` merges the synthetic brackets (recovering the response
/// from the frames alone) close to the noiseless truth.
#[test]
fn replayed_hdr_matches_the_noiseless_truth() {
    let scene = "[camera]\nwidth = 320\nheight = 240\n[light]\ncount = 2\n";
    let (dir, rec) = util::synth(scene, &[]);
    let out = dir.join("out");
    util::replay(&rec, &out, &[]);
    let scene = Scene::from_toml_file(&rec.join("truth/scene.toml")).unwrap();
    let times = scene.exposure_times();
    let r = render(&scene, scene.seed);
    for k in 0..2 {
        let truth = &r.radiance[k];
        let got = imageio::read_hdr_exr(&out.join(format!("hdr/light-{k:02}.exr"))).unwrap();
        // The merge is relative up to one scale per channel: fix it by the median ratio.
        let mut rel: Vec<f64> = Vec::new();
        for c in 0..3 {
            let usable: Vec<usize> = (0..truth.pixels())
                .filter(|&i| {
                    r.truth.labels[i] != label::BACKGROUND
                        && times.iter().any(|&t| {
                            let z = r.truth.response.code(c, truth.rgb[i][c] as f64 * t);
                            (10.0..=245.0).contains(&z)
                        })
                })
                .collect();
            let valid: Vec<usize> = usable.iter().copied().filter(|&i| got.valid[i]).collect();
            assert!(
                valid.len() * 100 >= usable.len() * 99,
                "light {k} ch {c}: {} of {} valid",
                valid.len(),
                usable.len()
            );
            let mut ratios: Vec<f64> = valid
                .iter()
                .map(|&i| got.rgb[i][c] as f64 / truth.rgb[i][c] as f64)
                .collect();
            ratios.sort_by(f64::total_cmp);
            let s = ratios[ratios.len() / 2];
            rel.extend(ratios.iter().map(|q| (q / s - 1.0).abs()));
        }
        rel.sort_by(f64::total_cmp);
        let med = rel[rel.len() / 2];
        eprintln!(
            "replay light {k}: median relative HDR error {:.3}% over {} samples",
            med * 100.0,
            rel.len()
        );
        assert!(med <= TOL_HDR_MEDIAN_REL, "light {k}: {med}");
    }
}

// The lights issue's bounds (`util::issue3`: sphere centre 0.1 px, radius 0.2 px, light
// position 0.5% of its distance, intensity 1%), checked on the truth radiance of the
// default scene with the core's detectors: the truth files and the renderer agree with the
// geometry stage's conventions (pixel centres, pinhole model, mm, intensity units). The
// light position bound is met at 1280×960 (below); at the default 640×480 the
// triangulation from 20 mm balls 200 mm apart is worse conditioned (measured up to 1.4% at
// +20°, with peaks and circles still within 0.1 px of the truth).
/// Stray-light irradiance for the detection check (0.2% of the light's at the target).
const AMBIENT: f64 = 0.002;
/// Image size of the check.
const SIZE: (u32, u32) = (1280, 960);
/// The geometry stage on noiseless radiance, each bound twice the figure measured (and
/// within the lights issue's, `util::issue3`): sphere centres 0.034 px, radii 0.042 px,
/// highlight peaks 0.003 px from the mirror points, light positions 0.13% of the distance,
/// intensities 0.40%.
const TOL_NOISELESS_CENTRE_PX: f64 = 0.07;
const TOL_NOISELESS_RADIUS_PX: f64 = 0.085;
const TOL_NOISELESS_PEAK_PX: f64 = 0.006;
const TOL_NOISELESS_POSITION_FRACTION: f64 = 0.0026;
const TOL_NOISELESS_INTENSITY_FRACTION: f64 = 0.008;
const _: () = assert!(
    TOL_NOISELESS_CENTRE_PX <= issue3::TOL_CENTRE_PX
        && TOL_NOISELESS_RADIUS_PX <= issue3::TOL_RADIUS_PX
        && TOL_NOISELESS_POSITION_FRACTION <= issue3::TOL_LIGHT_POSITION_FRACTION
        && TOL_NOISELESS_INTENSITY_FRACTION <= issue3::TOL_INTENSITY_FRACTION
);

#[test]
fn core_geometry_stage_recovers_the_truth_from_noiseless_radiance() {
    use spherefit::geometry::{self, Camera, DetectParams, Intrinsics};
    use spherefit::lights;
    let mut s = Scene::preset(Preset::Stripes).with_size(SIZE.0, SIZE.1);
    s.exposures.count = 1;
    // Faint stray light, so the limbs no position lights are visible to the detector.
    s.light.ambient = [AMBIENT; 3];
    let r = render(&s, 1);
    let t = &r.truth;
    let cam = Camera::Pinhole(Intrinsics {
        fx: t.camera.fx,
        fy: t.camera.fy,
        cx: t.camera.cx,
        cy: t.camera.cy,
        dist: [0.0; 5],
    });
    // Max over lights, as a detector sees the spheres.
    let mut max = r.radiance[0].clone();
    for img in &r.radiance[1..] {
        for (m, p) in max.rgb.iter_mut().zip(&img.rgb) {
            for c in 0..3 {
                m[c] = m[c].max(p[c]);
            }
        }
    }
    let found = geometry::find_circles(&max, &DetectParams::default());
    let truths: Vec<_> = std::iter::once(&t.target).chain(&t.balls).collect();
    let mut circles = Vec::new();
    for (k, st) in truths.iter().enumerate() {
        let o = st.outline;
        let (d, ce, re) = match_detection(&found, o.cx, o.cy, o.r);
        let (d, re) = (d.circle, re.abs());
        eprintln!(
            "sphere {k}: centre error {ce:.4} px, radius error {re:.4} px (r {:.2})",
            o.r
        );
        circles.push((d, ce, re));
    }
    for (k, (_, ce, re)) in circles.iter().enumerate() {
        assert!(
            *ce <= TOL_NOISELESS_CENTRE_PX && *re <= TOL_NOISELESS_RADIUS_PX,
            "sphere {k}: {ce} {re}"
        );
    }
    let circles: Vec<_> = circles.into_iter().map(|c| c.0).collect();
    let balls: Vec<_> = (0..t.balls.len())
        .map(|k| geometry::sphere_from_circle(&cam, &circles[k + 1], t.balls[k].radius_mm))
        .collect();
    for (k, light) in t.lights.iter().enumerate() {
        let peaks: Vec<[f64; 2]> = (0..balls.len())
            .map(|b| lights::highlight_peak_on(&r.radiance[k], &circles[b + 1], b).unwrap())
            .collect();
        for (b, pk) in peaks.iter().enumerate() {
            let want = light.highlights_px[b];
            let off = (pk[0] - want[0]).hypot(pk[1] - want[1]);
            eprintln!(
                "light {k} ball {b}: peak found {:.3?}, mirror point {:.3?}, off by {off:.4} px",
                pk, want,
            );
            assert!(
                off <= TOL_NOISELESS_PEAK_PX,
                "light {k} ball {b}: peak {off} px from the mirror point"
            );
        }
        let got = lights::light_from_balls(&cam, &balls, &peaks).unwrap();
        let p = got.position.unwrap();
        let err = (0..3)
            .map(|a| (p[a] - light.position_mm[a]).powi(2))
            .sum::<f64>()
            .sqrt();
        let frac = err / light.distance_mm;
        eprintln!(
            "light {k}: position error {err:.3} mm ({:.4}% of {:.0} mm)",
            frac * 100.0,
            light.distance_mm
        );
        assert!(frac <= TOL_NOISELESS_POSITION_FRACTION, "light {k}: {frac}");
        // Intensity from the card's centre pixel and the truth pose.
        let cc = t.card.centre_mm;
        let [u, v] = [
            t.camera.cx + t.camera.fx * cc[0] / -cc[2],
            t.camera.cy - t.camera.fy * cc[1] / -cc[2],
        ];
        let idx = v as usize * s.camera.width as usize + u as usize;
        assert_eq!(t.labels[idx], label::CARD);
        // The card point under that pixel centre.
        let (o, d) = cam.ray(u.floor() + 0.5, v.floor() + 0.5);
        let n = t.card.normal;
        let tt = ((cc[0] - o[0]) * n[0] + (cc[1] - o[1]) * n[1] + (cc[2] - o[2]) * n[2])
            / (d[0] * n[0] + d[1] * n[1] + d[2] * n[2]);
        let x = [0, 1, 2].map(|a| o[a] + tt * d[a]);
        // Minus the stray light (a dark frame would remove it on the rig).
        let rad = r.radiance[k].rgb[idx].map(|q| q as f64 - 0.18 / std::f64::consts::PI * AMBIENT);
        // With the light position recovered above, as the pipeline would.
        let i = lights::light_intensity(&got, rad, x, n).unwrap();
        for (ch, (got_i, want)) in i.iter().zip(&light.intensity).enumerate() {
            let e = rel_err(*got_i, *want);
            eprintln!("light {k} ch {ch}: intensity error {:.4}%", e * 100.0);
            assert!(
                e <= TOL_NOISELESS_INTENSITY_FRACTION,
                "light {k} ch {ch}: {got_i} vs {want}"
            );
        }
    }
}

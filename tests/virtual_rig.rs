//! The virtual rig (issue 14 item 1): `spherefit-rig --config board/rig-virtual.toml
//! --camera synth:SCENE --arm virtual` runs the whole session with no hardware, through
//! `app::run_with` (what the binary runs):
//!
//! * at the scene's own arm angles and bracket it records `spherefit synth`'s frames, byte
//!   for byte (the arm geometry maps each plan position to the scene's light);
//! * `spherefit replay` of its recording gives the rig's `material.json`, `weights.exr` and
//!   `fit-history.json` byte for byte, and so does the replay of `spherefit synth`'s;
//! * `abort` mid-session and `--resume` complete the same frames and the same material (the
//!   camera's noise follows the position, not the run);
//! * bad choices fail before anything moves, naming the field or file.

use std::path::{Path, PathBuf};
use std::time::Instant;

use spherefit_board::app::{self, ConsoleIo, Hooks, OneLine, RigArgs};
use spherefit_board::session::Outcome;
use spherefit_board::storage::read_manifest;
use spherefit_testkit::transcript::{Keys, Transcript};

use crate::util;

/// The fit's outputs that must come out bit-identical from the same frames.
const FIT_OUTPUTS: [&str; 3] = ["material.json", "weights.exr", "fit-history.json"];

/// The stripes preset at 480×360: small enough for a quick session, large enough for the
/// layout (target, balls, card) to be found.
const SCENE: &str = "preset = \"stripes\"\n[camera]\nwidth = 480\nheight = 360\n";

fn board_file(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../board")
        .join(name)
}

fn args(config: &Path, camera: &str, out: &Path) -> RigArgs {
    RigArgs {
        config: config.to_path_buf(),
        camera: Some(camera.to_string()),
        arm: Some("virtual".into()),
        console: None,
        out: Some(out.to_path_buf()),
        resume: false,
        plan: None,
    }
}

fn hooks() -> (Hooks<'static>, Transcript) {
    let (io, _keys, out) = console();
    (hooks_of(io), out)
}

/// A console that starts at once, the sender of its keys, and its transcript.
fn console() -> (ConsoleIo, std::sync::mpsc::Sender<Vec<u8>>, Transcript) {
    let (keys, tx) = Keys::new();
    let out = Transcript::default();
    let io = ConsoleIo {
        input: Box::new(keys),
        output: Box::new(out.clone()),
        autostart: true,
    };
    (io, tx, out)
}

fn hooks_of(io: ConsoleIo) -> Hooks<'static> {
    Hooks {
        console: Some(io),
        ..Hooks::default()
    }
}

/// Panics unless every frame file of recording `a` equals the same frame of `b`.
#[track_caller]
fn assert_same_frames(a: &Path, b: &Path) -> usize {
    let (ma, mb) = (read_manifest(a).unwrap(), read_manifest(b).unwrap());
    assert_eq!(ma.positions.len(), mb.positions.len());
    let mut frames = 0;
    for (k, (pa, pb)) in ma.positions.iter().zip(&mb.positions).enumerate() {
        assert_eq!(
            (pa.commanded, pa.reported),
            (pb.commanded, pb.reported),
            "{k}"
        );
        assert_eq!(pa.frames.len(), pb.frames.len());
        for (fa, fb) in pa.frames.iter().zip(&pb.frames) {
            let read = |dir: &Path, f: &str| std::fs::read(dir.join(f)).unwrap();
            assert!(
                read(a, &fa.file) == read(b, &fb.file),
                "position {k}: {} differs from {}",
                a.join(&fa.file).display(),
                b.join(&fb.file).display()
            );
            assert_eq!(fa.exposure_reported_s, fb.exposure_reported_s);
            frames += 1;
        }
    }
    frames
}

#[track_caller]
fn assert_same_fit(a: &Path, b: &Path, what: &str) {
    for name in FIT_OUTPUTS {
        let (x, y) = (a.join(name), b.join(name));
        let read = |p: &Path| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(
            read(&x) == read(&y),
            "{what}: {} and {} differ",
            x.display(),
            y.display()
        );
    }
}

#[test]
fn virtual_rig_records_synths_frames_and_replays_to_the_same_material() {
    // `spherefit synth --scene DIR/scene.toml --out DIR/rec`.
    let (tmp, src) = util::synth(SCENE, &[]);
    let scene = tmp.join("scene.toml");

    let out = tmp.path().join("rig");
    let (h, transcript) = hooks();
    let t0 = Instant::now();
    let report = app::run_with(
        &args(
            &board_file("rig-virtual.toml"),
            &format!("synth:{}", scene.display()),
            &out,
        ),
        h,
    )
    .unwrap_or_else(|e| panic!("{}\n{}", OneLine(&e), transcript.text()));
    let rig_s = t0.elapsed().as_secs_f64();
    assert_eq!(report.outcome, Outcome::Completed, "{}", transcript.text());
    assert_eq!((report.committed, report.planned), (7, 7));
    let t = transcript.text();
    for state in ["homing", "moving", "capturing", "fitting", "done"] {
        assert!(
            t.contains(&format!("state={state}")),
            "no state={state} in\n{t}"
        );
    }

    // The same frames as `spherefit synth`, file for file, at the same arm angles.
    let (rig, syn) = (
        read_manifest(&out.join("recording")).unwrap(),
        read_manifest(&src).unwrap(),
    );
    assert_eq!(rig.header.camera, syn.header.camera);
    assert_eq!(rig.header.intrinsics, syn.header.intrinsics);
    assert_eq!(rig.header.geometry, syn.header.geometry);
    assert_eq!(rig.header.exposures_s, syn.header.exposures_s);
    assert_eq!(assert_same_frames(&out.join("recording"), &src), 35);

    // Its recording replays to its own material, and synth's recording to the same.
    let t1 = Instant::now();
    let replayed = tmp.path().join("replay");
    util::replay(&out.join("recording"), &replayed, &[]);
    let replay_s = t1.elapsed().as_secs_f64();
    assert_same_fit(
        &replayed,
        &out,
        "spherefit replay of the virtual rig's recording",
    );
    let from_synth = tmp.path().join("replay-synth");
    util::replay(&src, &from_synth, &[]);
    assert_same_fit(&from_synth, &out, "spherefit replay of synth's recording");
    println!("virtual rig: session {rig_s:.1} s, spherefit replay {replay_s:.1} s");
}

#[test]
fn virtual_rig_refuses_bad_choices_before_anything_moves() {
    let tmp = util::Dir::new();
    let scene = tmp.write("scene.toml", SCENE);
    let run = |config: &Path, camera: &str, arm: Option<&str>| {
        let out = tmp.path().join("out");
        let mut a = args(config, camera, &out);
        a.arm = arm.map(Into::into);
        let (h, _) = hooks();
        let e = app::run_with(&a, h).expect_err("must fail");
        assert!(
            !out.join("recording").exists(),
            "a refused run left a recording"
        );
        OneLine(&e).to_string()
    };
    let cfg = board_file("rig-virtual.toml");
    // A scene that does not exist: the file is named.
    let e = run(&cfg, "synth:/nonexistent/scene.toml", Some("virtual"));
    assert!(
        e.contains("/nonexistent/scene.toml") && e.contains("not `stripes`, `marble`"),
        "{e}"
    );
    // A scene file with a bad value: file, field and line.
    let bad = tmp.write("bad.toml", "[camera]\nwidth = 0\n");
    let e = run(&cfg, &format!("synth:{}", bad.display()), Some("virtual"));
    assert!(
        e.contains("bad.toml") && e.contains("width") && e.contains("line 2"),
        "{e}"
    );
    // The synthetic camera with a GRBL arm: its light is the virtual arm's.
    let e = run(&cfg, "synth:stripes", Some("grbl:/dev/null"));
    assert!(e.contains("camera.synth"), "{e}");
    // A plan outside the virtual arm's travel, refused before homing.
    let wide = tmp.path().join("wide.toml");
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        "positions = [-60.0, -40.0, -20.0, 0.0, 20.0, 40.0, 60.0]",
        "positions = [-60.0, 0.0, 95.0]",
    );
    assert!(text.contains("95.0"));
    std::fs::write(&wide, text).unwrap();
    let e = run(
        &wide,
        &format!("synth:{}", scene.display()),
        Some("virtual"),
    );
    assert!(
        e.contains("session.positions") && e.contains("95") && e.contains("travel"),
        "{e}"
    );
}

#[test]
fn virtual_rig_abort_then_resume_gives_the_same_frames_and_material() {
    let (tmp, src) = util::synth(SCENE, &[]);
    let camera = format!("synth:{}", tmp.join("scene.toml").display());
    let cfg = board_file("rig-virtual.toml");
    let out = tmp.join("rig");
    let (io, keys, transcript) = console();
    let first = std::thread::scope(|s| {
        let a = args(&cfg, &camera, &out);
        let run = s.spawn(move || app::run_with(&a, hooks_of(io)));
        transcript.wait_for("event=committed state=committing light=3/7");
        keys.send(b"abort\n".to_vec()).unwrap();
        run.join().unwrap()
    })
    .unwrap_or_else(|e| panic!("{}", OneLine(&e)));
    let Outcome::Aborted { next } = first.outcome else {
        panic!("not aborted: {:?}\n{}", first.outcome, transcript.text());
    };
    assert!((3..7).contains(&next), "next={next}");
    let mut a = args(&cfg, &camera, &out);
    a.resume = true;
    let (h, transcript) = hooks();
    let second = app::run_with(&a, h).unwrap_or_else(|e| panic!("{}", OneLine(&e)));
    assert_eq!(second.outcome, Outcome::Completed, "{}", transcript.text());
    assert_eq!((second.resumed_from, second.committed), (next, 7));
    // Frames and material as if never interrupted: synth's frames, synth's material.
    assert_eq!(assert_same_frames(&out.join("recording"), &src), 35);
    let from_synth = tmp.join("replay-synth");
    util::replay(&src, &from_synth, &[]);
    assert_same_fit(
        &from_synth,
        &out,
        "the resumed virtual rig against synth's replay",
    );
}

/// `board/rig-virtual-adaptive.toml` with K = 2 (the selection would triple the fit's time)
/// and the given target and most positions, written into `dir`.
fn adaptive_config(dir: &util::Dir, target: f64, max: usize) -> PathBuf {
    let text = std::fs::read_to_string(board_file("rig-virtual-adaptive.toml")).unwrap();
    let text = text
        .replace(
            "target_rel_sigma = 0.01",
            &format!("target_rel_sigma = {target:?}"),
        )
        .replace("max_positions = 12", &format!("max_positions = {max}"))
        .replace("materials = \"auto\"", "materials = 2");
    assert!(text.contains(&format!("max_positions = {max}")), "{text}");
    dir.write(format!("adaptive-{max}.toml"), &text)
}

/// The adaptive plan (issue 14 item 3) on the virtual rig: the opening positions, then each
/// one chosen by the predicted uncertainty among the candidates, noted in the recording and
/// in `plan.json`, shown on the console; `spherefit replay` of the recording makes the same
/// choices (its replay devices refuse any other position) and gives the same outputs byte
/// for byte, whether the plan ran to `max_positions` or stopped at its target.
#[test]
fn virtual_rig_adaptive_plan_chooses_notes_and_replays_the_same() {
    let tmp = util::Dir::new();
    let scene = tmp.write("scene.toml", SCENE);
    let camera = format!("synth:{}", scene.display());
    let mut outputs = FIT_OUTPUTS.to_vec();
    outputs.push("plan.json");
    // (target, most positions, positions expected): a target no σ reaches runs to the
    // cap; one every σ is under already stops after the opening positions.
    for (target, max, expect) in [(1e-6, 5, 5), (0.5, 6, 3)] {
        let cfg = adaptive_config(&tmp, target, max);
        let out = tmp.path().join(format!("rig-{max}"));
        let (h, transcript) = hooks();
        let report = app::run_with(&args(&cfg, &camera, &out), h)
            .unwrap_or_else(|e| panic!("{}\n{}", OneLine(&e), transcript.text()));
        let t = transcript.text();
        assert_eq!(report.outcome, Outcome::Completed, "{t}");
        assert_eq!((report.committed, report.planned), (expect, max), "{t}");

        let m = read_manifest(&out.join("recording")).unwrap();
        let plan = m.header.plan.clone().expect("header.plan in the recording");
        assert_eq!(plan.opening, vec![-60.0, 0.0, 60.0]);
        assert_eq!((plan.max_positions, plan.target_rel_sigma), (max, target));
        for (k, p) in m.positions.iter().enumerate() {
            let chosen = p.chosen.as_ref().expect("positions[k].chosen");
            if k < 3 {
                assert_eq!(
                    (chosen.reason.as_str(), p.commanded),
                    ("opening", plan.opening[k])
                );
            } else {
                assert_eq!(chosen.reason, "predicted", "position {k}: {chosen:?}");
                assert!(plan.candidates.contains(&p.commanded), "{}", p.commanded);
                let (now, after) = (
                    chosen.worst_rel_sigma.unwrap(),
                    chosen.predicted_rel_sigma.unwrap(),
                );
                assert!(
                    after < now,
                    "position {k}: predicted {after} not below {now}"
                );
            }
        }
        let pj = util::read_json(&out.join("plan.json"));
        let decisions = pj["positions"].as_array().unwrap();
        assert_eq!(decisions.len(), expect);
        if expect > 3 {
            // Every decision after the opening scored the candidates left, and chose the
            // best predicted one.
            let d = &decisions[3];
            let scored = d["candidates"].as_array().unwrap();
            assert!(scored.len() > 10, "{d}");
            let best = scored
                .iter()
                .filter(|c| c["samples"].as_u64().unwrap() > 0)
                .map(|c| c["predicted_rel_sigma"].as_f64().unwrap())
                .fold(f64::INFINITY, f64::min);
            assert_eq!(d["predicted_rel_sigma"].as_f64().unwrap(), best);
            assert!(t.contains("event=plan") && t.contains("predicted"), "{t}");
            assert!(
                pj["stopped"].as_str().unwrap().contains("max_positions"),
                "{pj}"
            );
        } else {
            assert!(
                pj["stopped"].as_str().unwrap().contains("target reached"),
                "{pj}"
            );
            assert!(t.contains("stop: target reached"), "{t}");
        }

        let replayed = tmp.path().join(format!("replay-{max}"));
        util::replay(&out.join("recording"), &replayed, &["--materials", "2"]);
        for name in &outputs {
            let read = |d: &Path| std::fs::read(d.join(name)).unwrap();
            assert!(
                read(&out) == read(&replayed),
                "max {max}: {name} differs between the rig and its replay"
            );
        }
        if expect > 4 {
            // A recording cut short (its last position dropped from the manifest): replay
            // makes the same choices as far as it goes and ends where the recording does,
            // saying where the plan would have gone.
            let cut = tmp.path().join("cut");
            spherefit_testkit::recording::copy_tree(&out.join("recording"), &cut);
            let mut v = util::read_json(&cut.join("manifest.json"));
            let gone = v["positions"].as_array_mut().unwrap().pop().unwrap();
            std::fs::write(cut.join("manifest.json"), v.to_string()).unwrap();
            let r = tmp.path().join("replay-cut");
            util::replay(&cut, &r, &["--materials", "2"]);
            let pj = util::read_json(&r.join("plan.json"));
            let stopped = pj["stopped"].as_str().unwrap();
            assert!(
                stopped.contains("the recording ends after 4 positions")
                    && stopped
                        .contains(&format!("go on at {}", gone["commanded"].as_f64().unwrap())),
                "{stopped}"
            );
            assert_eq!(pj["positions"].as_array().unwrap().len(), 4);
        }
    }
}

//! The damaged-input corpus (issue 15, item 2): every input format of the desktop tools and
//! the rig, each case a small directory generated deterministically from a few valid inputs
//! (a 16-bit and an 8-bit recording, a merged-HDR recording, a bracket with its times file,
//! a photometric set, a rig config, a calibration file) and then damaged one way.
//!
//! [`generate`] writes every case under `root/NNN-format-name/` as `in/` (the inputs, never
//! to be changed) and `out/` (the only place the command may write), and returns the cases:
//! the command line (with `{in}` and `{out}` standing for those two directories), and the
//! expected outcome, a clear error naming the file and field, or a defined result. The
//! runner is `tests/corpus.rs`; `tests/data/corpus/README.md` lists the formats and how
//! the cases were chosen. Nothing here is random: the same cases, byte for byte, each run.

use std::path::{Path, PathBuf};

use crate::recording::copy_tree;

use spherefit::{FrameView, HdrImage};
use spherefit_board::device::{CameraInfo, Frame, FrameData};
use spherefit_board::storage::imageio::{self, LdrImage};
use spherefit_board::storage::{GeometryHints, Header, RecordingWriter};

/// Which binary a case runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tool {
    /// `spherefit`.
    Spherefit,
    /// `spherefit-rig`.
    Rig,
}

/// What a case must end in (besides: no panic, no abort, no hang, no write outside `out/`,
/// inputs unchanged).
#[derive(Debug, Clone, PartialEq)]
pub enum Expect {
    /// Exit 0; stdout contains each string; each `absent` path (relative to `out/`) does not
    /// exist afterwards, each `present` one does.
    Ok {
        /// Substrings of stdout.
        stdout: Vec<String>,
        /// Files that must not exist in `out/` afterwards.
        absent: Vec<String>,
        /// Files that must exist in `out/` afterwards.
        present: Vec<String>,
    },
    /// A non-zero exit whose stderr contains each string (the file, the field).
    Err(Vec<String>),
}

/// One corpus case.
#[derive(Debug, Clone)]
pub struct Case {
    /// `NNN-format-name`, also its directory's name.
    pub name: String,
    /// The input format damaged: `manifest`, `frame`, `exr`, `times`, `photometric`,
    /// `rig-config`, `calibration`.
    pub format: &'static str,
    /// The binary.
    pub tool: Tool,
    /// Arguments; `{in}` and `{out}` stand for the case's two directories.
    pub args: Vec<String>,
    /// The expected outcome.
    pub expect: Expect,
    /// The case's directory.
    pub dir: PathBuf,
}

fn err(parts: &[&str]) -> Expect {
    Expect::Err(parts.iter().map(|s| s.to_string()).collect())
}

fn ok(stdout: &[&str], absent: &[&str], present: &[&str]) -> Expect {
    let v = |x: &[&str]| x.iter().map(|s| s.to_string()).collect();
    Expect::Ok {
        stdout: v(stdout),
        absent: v(absent),
        present: v(present),
    }
}

/// CRC-32 (IEEE), for hand-made PNG chunks.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32(&body).to_be_bytes());
}

/// A PNG whose header claims `w`×`h` (8-bit, `color` 0 grey / 2 RGB) with a few bytes of
/// image data: what a "decompression bomb" or a damaged header looks like.
pub fn png_claiming(w: u32, h: u32, depth: u8, color: u8) -> Vec<u8> {
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[depth, color, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    // zlib stream of a few zero bytes (a valid start, far too short for the claimed size).
    chunk(
        &mut out,
        b"IDAT",
        &[0x78, 0x9c, 0x63, 0x60, 0x00, 0x00, 0x00, 0x02, 0x00, 0x01],
    );
    chunk(&mut out, b"IEND", &[]);
    out
}

fn write(path: &Path, bytes: impl AsRef<[u8]>) {
    if let Some(p) = path.parent() {
        std::fs::create_dir_all(p).unwrap_or_else(|e| panic!("create {}: {e}", p.display()));
    }
    std::fs::write(path, bytes).unwrap_or_else(|e| panic!("write {}: {e}", path.display()));
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()))
}

fn mkfifo(path: &Path) {
    let _ = std::fs::remove_file(path);
    let st = std::process::Command::new("mkfifo")
        .arg(path)
        .status()
        .expect("run mkfifo");
    assert!(st.success(), "mkfifo {}", path.display());
}

/// A deterministic scene: sample of pixel `i`, channel `c` under light `k` at exposure `t`.
fn sample(i: u32, c: u32, k: usize, t: f64, top: f64) -> u16 {
    let radiance = 40.0 * (1.0 + ((i * 7 + c * 3) % 23) as f64) * (1.0 + k as f64);
    (radiance * t).round().clamp(0.0, top) as u16
}

/// The header of the corpus' recordings.
fn header(w: u32, h: u32, channels: u8, bit_depth: u8) -> Header {
    Header {
        camera: CameraInfo {
            pixel_format: "synthetic".into(),
            width: w,
            height: h,
            channels,
            bit_depth,
        },
        intrinsics: None,
        geometry: GeometryHints::default(),
        exposures_s: vec![0.25, 1.0, 4.0],
        arm_units: "deg".into(),
        plan: None,
    }
}

/// A valid LDR recording of three positions (0, 20, 40 degrees), written by the board's
/// own writer.
pub fn ldr_recording(dir: &Path, w: u32, h: u32, channels: u8, bit_depth: u8) {
    let hd = header(w, h, channels, bit_depth);
    let top = ((1u32 << bit_depth) - 1) as f64;
    let mut wr = RecordingWriter::create(dir, hd.clone()).expect("create a corpus recording");
    for k in 0..3 {
        let at = 20.0 * k as f64;
        wr.begin_position(at).unwrap();
        for (j, &t) in hd.exposures_s.iter().enumerate() {
            let data: Vec<u16> = (0..w * h * channels as u32)
                .map(|s| sample(s / channels as u32, s % channels as u32, k, t, top))
                .collect();
            let frame = Frame {
                data: FrameData::Ldr(
                    FrameView::new_checked(&data, w, h, channels, bit_depth).unwrap(),
                ),
                sequence: j as u64,
                timestamp_us: 1000 * j as u64,
                exposure_s: t,
            };
            wr.write_frame(&frame, t).unwrap();
        }
        wr.commit_position(at).unwrap();
    }
}

/// A valid merged-HDR recording of two positions, 8×4.
pub fn hdr_recording(dir: &Path) {
    let (w, h) = (8u32, 4u32);
    let mut hd = header(w, h, 3, 16);
    hd.exposures_s = vec![1.0];
    let mut wr = RecordingWriter::create(dir, hd).unwrap();
    for k in 0..2 {
        let img = HdrImage::from_parts(
            w,
            h,
            (0..w * h)
                .map(|i| [0.1 * (1 + i) as f32, 0.2 * (1 + k) as f32, 0.5])
                .collect(),
            (0..w * h).map(|i| i % 5 != 0).collect(),
        )
        .unwrap();
        wr.begin_position(30.0 * k as f64).unwrap();
        wr.write_frame(
            &Frame {
                data: FrameData::Hdr(&img),
                sequence: 0,
                timestamp_us: 0,
                exposure_s: 1.0,
            },
            1.0,
        )
        .unwrap();
        wr.commit_position(30.0 * k as f64).unwrap();
    }
}

/// Rewrites `hdr/light-NN.exr` of a merged-HDR recording with the given planes.
fn write_hdr_planes(path: &Path, w: u32, h: u32, planes: &[(&str, Vec<f32>)]) {
    let ch: Vec<(&str, &[f32])> = planes.iter().map(|(n, v)| (*n, v.as_slice())).collect();
    imageio::write_exr_channels(path, w, h, &ch).unwrap();
}

fn hdr_planes(w: u32, h: u32) -> Vec<(&'static str, Vec<f32>)> {
    let n = (w * h) as usize;
    vec![
        ("R", vec![0.5; n]),
        ("G", vec![0.25; n]),
        ("B", vec![0.125; n]),
        ("valid", vec![1.0; n]),
    ]
}

/// A bracket of three 8-bit RGB 16×8 PNGs and its times file.
fn bracket(dir: &Path) {
    let (w, h) = (16u32, 8u32);
    let mut times = String::from("# name seconds\n");
    for (j, t) in [0.25f64, 1.0, 4.0].into_iter().enumerate() {
        let data: Vec<u16> = (0..w * h * 3)
            .map(|s| sample(s / 3, s % 3, 0, t, 255.0))
            .collect();
        let img = LdrImage {
            width: w,
            height: h,
            channels: 3,
            bit_depth: 8,
            data,
        };
        imageio::write_png(&dir.join(format!("b{j}.png")), &img).unwrap();
        times.push_str(&format!("b{j}.png {t}\n"));
    }
    write(&dir.join("times.txt"), times);
}

/// A photometric set (DiLiGenT layout) of three 16-bit grey 16×16 images of a lit disc.
fn photometric(dir: &Path) {
    let (w, h) = (16u32, 16u32);
    std::fs::create_dir_all(dir).unwrap();
    let dirs = [[0.0, 0.0, 1.0], [0.6, 0.0, 0.8], [0.0, 0.6, 0.8]];
    let mut names = String::new();
    for (k, l) in dirs.iter().enumerate() {
        let data: Vec<u16> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 + 0.5 - 8.0, 8.0 - ((i / w) as f64 + 0.5));
                let r2 = (x * x + y * y) / 36.0;
                if r2 >= 1.0 {
                    return 0;
                }
                let n = [x / 6.0, y / 6.0, (1.0 - r2).sqrt()];
                let d = (n[0] * l[0] + n[1] * l[1] + n[2] * l[2]).max(0.0);
                (30000.0 * d) as u16
            })
            .collect();
        let img = LdrImage {
            width: w,
            height: h,
            channels: 1,
            bit_depth: 16,
            data,
        };
        imageio::write_png(&dir.join(format!("{k:03}.png")), &img).unwrap();
        names.push_str(&format!("{k:03}.png\n"));
    }
    write(&dir.join("filenames.txt"), names);
    write(
        &dir.join("light_directions.txt"),
        "0 0 1\n0.6 0 0.8\n0 0.6 0.8\n",
    );
    write(&dir.join("light_intensities.txt"), "1 1 1\n1 1 1\n1 1 1\n");
}

/// A valid OpenCV calibration file for a `w`×`h` camera (YAML).
fn calib_yaml(w: u32, h: u32, fx: &str, extra: &str) -> String {
    format!(
        "%YAML:1.0\n---\nimage_width: {w}\nimage_height: {h}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {fx}, 0., 8., 0., 100., 4., 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0., 0., 0., 0., 0.{extra} ]\n"
    )
}

/// A rig config over a replay camera (`{in}/rec`) and a GRBL port that does not exist, so
/// a valid config ends at the arm, naming it.
fn rig_toml(input: &Path, out: &Path) -> String {
    format!(
        "[camera]\nreplay = \"{}\"\n\n[arm]\ngrbl = \"/nonexistent/spherefit-corpus-tty\"\nbaud = 115200\nunits = \"deg\"\n\n[session]\npositions = [0.0, 20.0, 40.0]\nexposures_s = [0.25, 1.0, 4.0]\nout = \"{}\"\n\n[geometry]\ntarget_radius_mm = 25.0\n",
        input.join("rec").display(),
        out.display()
    )
}

/// Builds the cases one by one: each gets its directory, the generator fills `in/`.
struct Builder {
    root: PathBuf,
    cases: Vec<Case>,
}

impl Builder {
    fn add(
        &mut self,
        format: &'static str,
        name: &str,
        tool: Tool,
        args: &[&str],
        expect: Expect,
        fill: impl FnOnce(&Path, &Path),
    ) {
        let name = format!("{:03}-{format}-{name}", self.cases.len());
        let dir = self.root.join(&name);
        let (input, out) = (dir.join("in"), dir.join("out"));
        std::fs::create_dir_all(&input).unwrap();
        std::fs::create_dir_all(&out).unwrap();
        fill(&input, &out);
        self.cases.push(Case {
            name,
            format,
            tool,
            args: args.iter().map(|s| s.to_string()).collect(),
            expect,
            dir,
        });
    }
}

/// A damage done to a manifest, as JSON.
type JsonEdit = Box<dyn Fn(&mut serde_json::Value)>;
/// A damage done to a text file.
type TextEdit = Box<dyn Fn(String) -> String>;

/// Edits a recording's manifest text.
fn edit_manifest(rec: &Path, f: impl FnOnce(&str) -> String) {
    let p = rec.join("manifest.json");
    let text = String::from_utf8(read(&p)).unwrap();
    let new = f(&text);
    assert_ne!(new, text, "the edit changed nothing in {}", p.display());
    write(&p, new);
}

/// Edits the manifest as JSON.
fn edit_json(rec: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    edit_manifest(rec, |text| {
        let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
        f(&mut v);
        serde_json::to_string_pretty(&v).unwrap()
    });
}

const REPLAY: &[&str] = &["replay", "{in}/rec", "--out", "{out}"];
const REPLAY_LINEAR: &[&str] = &[
    "replay",
    "{in}/rec",
    "--out",
    "{out}",
    "--response",
    "linear",
];

/// Writes every case under `root` (created) and returns them, in order.
pub fn generate(root: &Path) -> Vec<Case> {
    std::fs::create_dir_all(root).unwrap();
    // The valid inputs every case starts from.
    let base = root.join("base");
    let rec16 = base.join("rec16");
    let rec8 = base.join("rec8");
    let rec12 = base.join("rec12");
    let rechdr = base.join("rechdr");
    ldr_recording(&rec16, 16, 4, 1, 16);
    ldr_recording(&rec8, 16, 8, 3, 8);
    ldr_recording(&rec12, 16, 4, 1, 12);
    hdr_recording(&rechdr);
    let mut b = Builder {
        root: root.to_path_buf(),
        cases: Vec::new(),
    };
    let s = Tool::Spherefit;
    let no_material = ok(
        &["no material was made"],
        &["material.json"],
        &["lights.json"],
    );

    // ---- manifest --------------------------------------------------------------------
    let with16 = &|i: &Path| copy_tree(&rec16, &i.join("rec"));
    let with8 = &|i: &Path| copy_tree(&rec8, &i.join("rec"));
    let withhdr = &|i: &Path| copy_tree(&rechdr, &i.join("rec"));

    b.add(
        "manifest",
        "valid-16bit",
        s,
        REPLAY,
        no_material.clone(),
        |i, _| with16(i),
    );
    b.add(
        "manifest",
        "valid-8bit-linear",
        s,
        REPLAY_LINEAR,
        no_material.clone(),
        |i, _| with8(i),
    );
    b.add(
        "manifest",
        "stale-material-removed",
        s,
        REPLAY,
        ok(
            &["no material was made"],
            &[
                "material.json",
                "weights.exr",
                "restored/light-00.png",
                "hdr/light-07.exr",
            ],
            &["hdr/light-02.exr"],
        ),
        |i, o| {
            with16(i);
            write(&o.join("material.json"), "{\"stale\": true}\n");
            write(&o.join("weights.exr"), "stale");
            write(&o.join("restored/light-00.png"), "stale");
            write(&o.join("hdr/light-07.exr"), "stale");
        },
    );
    let mlen = read(&rec16.join("manifest.json")).len();
    for cut in [0, 1, 10, mlen / 4, mlen / 2, mlen * 3 / 4, mlen - 3] {
        b.add(
            "manifest",
            &format!("truncated-at-{cut}"),
            s,
            REPLAY,
            err(&["manifest.json"]),
            |i, _| {
                with16(i);
                let p = i.join("rec/manifest.json");
                let t = read(&p);
                write(&p, &t[..cut]);
            },
        );
    }
    let json_cases: Vec<(&str, JsonEdit, Vec<&str>)> = vec![
        (
            "format",
            Box::new(|v| v["format"] = "other".into()),
            vec!["format"],
        ),
        (
            "version",
            Box::new(|v| v["version"] = 2.into()),
            vec!["version"],
        ),
        (
            "width-0",
            Box::new(|v| v["header"]["camera"]["width"] = 0.into()),
            vec!["camera.width"],
        ),
        (
            "width-max",
            Box::new(|v| v["header"]["camera"]["width"] = u32::MAX.into()),
            vec!["camera.width"],
        ),
        (
            "height-max",
            Box::new(|v| v["header"]["camera"]["height"] = u32::MAX.into()),
            vec!["camera.width"],
        ),
        (
            "width-height-max",
            Box::new(|v| {
                v["header"]["camera"]["width"] = u32::MAX.into();
                v["header"]["camera"]["height"] = u32::MAX.into();
            }),
            vec!["camera.width"],
        ),
        (
            "width-overflow-u32",
            Box::new(|v| v["header"]["camera"]["width"] = (1u64 << 32).into()),
            vec!["manifest.json"],
        ),
        (
            "width-negative",
            Box::new(|v| v["header"]["camera"]["width"] = (-16).into()),
            vec!["manifest.json"],
        ),
        (
            "channels-2",
            Box::new(|v| v["header"]["camera"]["channels"] = 2.into()),
            vec!["camera.channels"],
        ),
        (
            "bit-depth-0",
            Box::new(|v| v["header"]["camera"]["bit_depth"] = 0.into()),
            vec!["camera.bit_depth"],
        ),
        (
            "bit-depth-17",
            Box::new(|v| v["header"]["camera"]["bit_depth"] = 17.into()),
            vec!["camera.bit_depth"],
        ),
        (
            "bit-depth-8-of-16bit-frames",
            Box::new(|v| v["header"]["camera"]["bit_depth"] = 8.into()),
            vec!["exp-00.png", "16-bit PNG"],
        ),
        (
            "exposures-empty",
            Box::new(|v| v["header"]["exposures_s"] = serde_json::json!([])),
            vec!["exposures_s"],
        ),
        (
            "exposure-negative",
            Box::new(|v| v["header"]["exposures_s"][1] = (-1.0).into()),
            vec!["exposures_s[1]"],
        ),
        (
            "exposure-denormal",
            Box::new(|v| v["header"]["exposures_s"][0] = 5e-324.into()),
            vec!["exposures_s[0]"],
        ),
        (
            "exposure-huge",
            Box::new(|v| v["header"]["exposures_s"][0] = 1e300.into()),
            vec!["exposures_s[0]"],
        ),
        (
            "exposure-string",
            Box::new(|v| v["header"]["exposures_s"][0] = "fast".into()),
            vec!["manifest.json"],
        ),
        (
            "reported-exposure-denormal",
            Box::new(|v| v["positions"][0]["frames"][1]["exposure_reported_s"] = 5e-324.into()),
            vec!["positions[0].frames[1].exposure_reported_s"],
        ),
        (
            "reported-exposure-zero",
            Box::new(|v| v["positions"][2]["frames"][0]["exposure_reported_s"] = 0.0.into()),
            vec!["positions[2].frames[0].exposure_reported_s"],
        ),
        (
            "requested-exposure-negative",
            Box::new(|v| v["positions"][1]["frames"][2]["exposure_requested_s"] = (-4.0).into()),
            vec!["positions[1].frames[2].exposure_requested_s"],
        ),
        (
            "focal-negative",
            Box::new(|v| {
                v["header"]["intrinsics"] =
                    serde_json::json!({"fx": -3000.0, "fy": 3000.0, "cx": 8.0, "cy": 2.0})
            }),
            vec!["intrinsics.fx"],
        ),
        (
            "focal-zero",
            Box::new(|v| {
                v["header"]["intrinsics"] =
                    serde_json::json!({"fx": 3000.0, "fy": 0.0, "cx": 8.0, "cy": 2.0})
            }),
            vec!["intrinsics.fy"],
        ),
        (
            "focal-denormal",
            Box::new(|v| {
                v["header"]["intrinsics"] =
                    serde_json::json!({"fx": 5e-324, "fy": 3000.0, "cx": 8.0, "cy": 2.0})
            }),
            vec!["intrinsics.fx"],
        ),
        (
            "dist-short",
            Box::new(
                |v| v["header"]["intrinsics"] = serde_json::json!({"fx": 3000.0, "fy": 3000.0, "cx": 8.0, "cy": 2.0, "dist": [0, 0]}),
            ),
            vec!["manifest.json"],
        ),
        (
            "card-normal-zero",
            Box::new(|v| {
                v["header"]["geometry"]["card"] =
                    serde_json::json!({"center": [0, -90, -1500], "normal": [0, 0, 0], "size": 60})
            }),
            vec!["geometry.card.normal"],
        ),
        (
            "card-size-negative",
            Box::new(|v| {
                v["header"]["geometry"]["card"] =
                    serde_json::json!({"center": [0, -90, -1500], "normal": [0, 0, 1], "size": -60})
            }),
            vec!["geometry.card.size"],
        ),
        (
            "card-albedo-2",
            Box::new(
                |v| v["header"]["geometry"]["card"] = serde_json::json!({"center": [0, -90, -1500], "normal": [0, 0, 1], "size": 60, "albedo": 2.0}),
            ),
            vec!["geometry.card.albedo"],
        ),
        (
            "card-center-short",
            Box::new(|v| {
                v["header"]["geometry"]["card"] =
                    serde_json::json!({"center": [0, -90], "normal": [0, 0, 1], "size": 60})
            }),
            vec!["manifest.json"],
        ),
        (
            "target-radius-negative",
            Box::new(|v| v["header"]["geometry"]["target_radius_mm"] = (-40.0).into()),
            vec!["geometry.target_radius_mm"],
        ),
        (
            "ball-radius-zero",
            Box::new(|v| v["header"]["geometry"]["ball_radius_mm"] = 0.0.into()),
            vec!["geometry.ball_radius_mm"],
        ),
        (
            "target-circle-negative-r",
            Box::new(|v| {
                v["header"]["geometry"]["target_circle"] =
                    serde_json::json!({"cx": 8, "cy": 2, "r": -3})
            }),
            vec!["geometry.target_circle.r"],
        ),
        (
            "ball-circle-zero-r",
            Box::new(|v| {
                v["header"]["geometry"]["ball_circles"] =
                    serde_json::json!([{"cx": 8, "cy": 2, "r": 0}])
            }),
            vec!["geometry.ball_circles[0].r"],
        ),
        (
            "arm-units",
            Box::new(|v| v["header"]["arm_units"] = "furlongs".into()),
            vec!["arm_units"],
        ),
        (
            "unknown-field",
            Box::new(|v| v["header"]["camera"]["widht"] = 4.into()),
            vec!["manifest.json"],
        ),
        (
            "positions-empty",
            Box::new(|v| v["positions"] = serde_json::json!([])),
            vec!["no committed light positions"],
        ),
        (
            "positions-all-identical",
            Box::new(|v| {
                for k in 0..3 {
                    v["positions"][k]["commanded"] = 0.0.into();
                }
            }),
            vec!["positions[1].commanded"],
        ),
        (
            "position-duplicate",
            Box::new(|v| v["positions"][2]["commanded"] = 20.0.into()),
            vec!["positions[2].commanded", "positions[1]"],
        ),
        (
            "frame-path-dotdot",
            Box::new(|v| {
                v["positions"][0]["frames"][0]["file"] = "../rec/frames/light-00/exp-00.png".into()
            }),
            vec!["positions[0].frames[0].file"],
        ),
        (
            "frame-path-absolute",
            Box::new(|v| v["positions"][0]["frames"][0]["file"] = "/etc/passwd".into()),
            vec!["positions[0].frames[0].file"],
        ),
        (
            "frame-path-other-position",
            Box::new(|v| {
                v["positions"][1]["frames"][0]["file"] = "frames/light-00/exp-00.png".into()
            }),
            vec!["positions[1].frames[0].file", "light-01"],
        ),
        (
            "frame-path-outside-frames",
            Box::new(|v| v["positions"][0]["frames"][0]["file"] = "manifest.json".into()),
            vec!["positions[0].frames[0].file"],
        ),
        (
            "frame-path-repeated",
            Box::new(|v| {
                v["positions"][0]["frames"][2]["file"] = "frames/light-00/exp-00.png".into()
            }),
            vec!["positions[0].frames[2].file"],
        ),
        (
            "frame-path-empty",
            Box::new(|v| v["positions"][0]["frames"][0]["file"] = "".into()),
            vec!["positions[0].frames[0].file"],
        ),
        (
            "position-neither",
            Box::new(|v| v["positions"][1]["frames"] = serde_json::json!([])),
            vec!["positions[1]"],
        ),
        (
            "position-both",
            Box::new(|v| v["positions"][1]["hdr"] = "hdr/light-01.exr".into()),
            vec!["positions[1]"],
        ),
        (
            "sequence-negative",
            Box::new(|v| v["positions"][0]["frames"][0]["sequence"] = (-1).into()),
            vec!["manifest.json"],
        ),
        (
            "commanded-string",
            Box::new(|v| v["positions"][0]["commanded"] = "zero".into()),
            vec!["manifest.json"],
        ),
        (
            "frames-missing-exposure",
            Box::new(|v| {
                v["positions"][0]["frames"][1]
                    .as_object_mut()
                    .unwrap()
                    .remove("exposure_requested_s");
            }),
            vec!["manifest.json"],
        ),
    ];
    for (name, f, want) in json_cases {
        b.add("manifest", name, s, REPLAY, err(&want), |i, _| {
            with16(i);
            edit_json(&i.join("rec"), |v| f(v));
        });
    }
    b.add(
        "manifest",
        "not-json",
        s,
        REPLAY,
        err(&["manifest.json:1:"]),
        |i, _| {
            with16(i);
            write(&i.join("rec/manifest.json"), "this is not a manifest\n");
        },
    );
    b.add(
        "manifest",
        "not-utf8",
        s,
        REPLAY,
        err(&["manifest.json", "UTF-8"]),
        |i, _| {
            with16(i);
            write(&i.join("rec/manifest.json"), [0xff, 0xfe, 0x7b, 0x00]);
        },
    );
    b.add(
        "manifest",
        "nested-deep",
        s,
        REPLAY,
        err(&["manifest.json"]),
        |i, _| {
            with16(i);
            write(&i.join("rec/manifest.json"), "[".repeat(100_000));
        },
    );
    b.add(
        "manifest",
        "too-large",
        s,
        REPLAY,
        err(&["manifest.json", "limit"]),
        |i, _| {
            with16(i);
            let mut t = read(&i.join("rec/manifest.json"));
            t.resize(17 << 20, b' ');
            write(&i.join("rec/manifest.json"), t);
        },
    );
    b.add(
        "manifest",
        "fifo",
        s,
        REPLAY,
        err(&["manifest.json", "FIFO"]),
        |i, _| {
            with16(i);
            mkfifo(&i.join("rec/manifest.json"));
        },
    );
    b.add(
        "manifest",
        "directory",
        s,
        REPLAY,
        err(&["manifest.json", "directory"]),
        |i, _| {
            with16(i);
            std::fs::remove_file(i.join("rec/manifest.json")).unwrap();
            std::fs::create_dir(i.join("rec/manifest.json")).unwrap();
        },
    );
    b.add(
        "manifest",
        "missing",
        s,
        REPLAY,
        err(&["manifest.json"]),
        |i, _| {
            with16(i);
            std::fs::remove_file(i.join("rec/manifest.json")).unwrap();
        },
    );
    b.add(
        "manifest",
        "dev-zero",
        s,
        REPLAY,
        err(&["manifest.json", "character device"]),
        |i, _| {
            with16(i);
            std::fs::remove_file(i.join("rec/manifest.json")).unwrap();
            std::os::unix::fs::symlink("/dev/zero", i.join("rec/manifest.json")).unwrap();
        },
    );
    b.add(
        "manifest",
        "out-is-the-recording",
        s,
        &["replay", "{in}/rec", "--out", "{in}/rec"],
        err(&["holds a recording"]),
        |i, _| with16(i),
    );

    // ---- frames ----------------------------------------------------------------------
    let f0 = "rec/frames/light-01/exp-02.png";
    b.add(
        "frame",
        "missing",
        s,
        REPLAY,
        err(&["exp-02.png"]),
        |i, _| {
            with16(i);
            std::fs::remove_file(i.join(f0)).unwrap();
        },
    );
    b.add("frame", "empty", s, REPLAY, err(&["exp-02.png"]), |i, _| {
        with16(i);
        write(&i.join(f0), b"");
    });
    let flen = read(&rec16.join("frames/light-01/exp-02.png")).len();
    for cut in [8, 20, 33, flen / 2, flen - 12] {
        b.add(
            "frame",
            &format!("truncated-at-{cut}"),
            s,
            REPLAY,
            err(&["exp-02.png"]),
            |i, _| {
                with16(i);
                let t = read(&i.join(f0));
                write(&i.join(f0), &t[..cut]);
            },
        );
    }
    b.add(
        "frame",
        "not-png",
        s,
        REPLAY,
        err(&["exp-02.png"]),
        |i, _| {
            with16(i);
            write(&i.join(f0), "GIF89a not a png");
        },
    );
    for at in [16usize, 29, 41] {
        b.add(
            "frame",
            &format!("byte-flipped-at-{at}"),
            s,
            REPLAY,
            err(&["exp-02.png"]),
            |i, _| {
                with16(i);
                let mut t = read(&i.join(f0));
                let at = at.min(t.len() - 1);
                t[at] ^= 0x5a;
                write(&i.join(f0), t);
            },
        );
    }
    for (name, w, h, color) in [
        ("bomb-40000x30000", 40000u32, 30000u32, 2u8),
        ("bomb-100000x100000", 100000, 100000, 2),
        ("bomb-u32-max", u32::MAX, u32::MAX, 0),
        ("bomb-2pow31-minus-1", (1 << 31) - 1, (1 << 31) - 1, 0),
        ("bomb-20000x20000-grey", 20000, 20000, 0),
    ] {
        b.add(
            "frame",
            name,
            s,
            REPLAY,
            err(&["exp-02.png", "PNG header"]),
            move |i, _| {
                with16(i);
                write(&i.join(f0), png_claiming(w, h, 16, color));
            },
        );
    }
    b.add(
        "frame",
        "size-other-than-header",
        s,
        REPLAY,
        err(&["exp-02.png", "manifest camera"]),
        |i, _| {
            with16(i);
            let img = LdrImage {
                width: 4,
                height: 4,
                channels: 1,
                bit_depth: 16,
                data: vec![100; 16],
            };
            imageio::write_png(&i.join(f0), &img).unwrap();
        },
    );
    b.add(
        "frame",
        "rgb-in-grey-recording",
        s,
        REPLAY,
        err(&["exp-02.png", "manifest camera"]),
        |i, _| {
            with16(i);
            let img = LdrImage {
                width: 16,
                height: 4,
                channels: 3,
                bit_depth: 16,
                data: vec![100; 192],
            };
            imageio::write_png(&i.join(f0), &img).unwrap();
        },
    );
    b.add(
        "frame",
        "8bit-in-16bit-recording",
        s,
        REPLAY,
        err(&["exp-02.png", "8-bit PNG"]),
        |i, _| {
            with16(i);
            let img = LdrImage {
                width: 16,
                height: 4,
                channels: 1,
                bit_depth: 8,
                data: vec![100; 64],
            };
            imageio::write_png(&i.join(f0), &img).unwrap();
        },
    );
    let r8b = rec8.clone();
    b.add(
        "frame",
        "16bit-in-8bit-recording",
        s,
        REPLAY_LINEAR,
        err(&["exp-02.png", "16-bit PNG"]),
        move |i, _| {
            copy_tree(&r8b, &i.join("rec"));
            let img = LdrImage {
                width: 16,
                height: 8,
                channels: 3,
                bit_depth: 16,
                data: vec![40000; 384],
            };
            imageio::write_png(&i.join(f0), &img).unwrap();
        },
    );
    let r12 = rec12.clone();
    b.add("frame", "valid-12bit", s, REPLAY, no_material.clone(), {
        let r12 = r12.clone();
        move |i, _| copy_tree(&r12, &i.join("rec"))
    });
    b.add(
        "frame",
        "sample-above-12-bits",
        s,
        REPLAY,
        err(&["exp-02.png", "bit_depth 12"]),
        move |i, _| {
            copy_tree(&r12, &i.join("rec"));
            let img = LdrImage {
                width: 16,
                height: 4,
                channels: 1,
                bit_depth: 16,
                data: vec![65535; 64],
            };
            imageio::write_png(&i.join(f0), &img).unwrap();
        },
    );
    b.add(
        "frame",
        "1bit-png",
        s,
        REPLAY,
        err(&["exp-02.png"]),
        |i, _| {
            with16(i);
            // 16x4, 1-bit grey: 2 bytes a row.
            let mut out = Vec::new();
            let mut enc = png::Encoder::new(&mut out, 16, 4);
            enc.set_color(png::ColorType::Grayscale);
            enc.set_depth(png::BitDepth::One);
            let mut wr = enc.write_header().unwrap();
            let packed: Vec<u8> = (0..4).flat_map(|_| [0xaa, 0x55]).collect();
            wr.write_image_data(&packed).unwrap();
            drop(wr);
            write(&i.join(f0), out);
        },
    );
    b.add(
        "frame",
        "fifo",
        s,
        REPLAY,
        err(&["exp-02.png", "FIFO"]),
        |i, _| {
            with16(i);
            mkfifo(&i.join(f0));
        },
    );
    b.add(
        "frame",
        "directory",
        s,
        REPLAY,
        err(&["exp-02.png", "directory"]),
        |i, _| {
            with16(i);
            std::fs::remove_file(i.join(f0)).unwrap();
            std::fs::create_dir(i.join(f0)).unwrap();
        },
    );
    b.add(
        "frame",
        "symlink-to-dev-zero",
        s,
        REPLAY,
        err(&["exp-02.png", "character device"]),
        |i, _| {
            with16(i);
            std::fs::remove_file(i.join(f0)).unwrap();
            std::os::unix::fs::symlink("/dev/zero", i.join(f0)).unwrap();
        },
    );
    b.add(
        "frame",
        "symlinked-position-directory",
        s,
        REPLAY,
        err(&["light-01", "symbolic link"]),
        |i, _| {
            with16(i);
            let d = i.join("rec/frames/light-01");
            copy_tree(&d, &i.join("elsewhere"));
            std::fs::remove_dir_all(&d).unwrap();
            std::os::unix::fs::symlink(i.join("elsewhere"), &d).unwrap();
        },
    );
    b.add(
        "frame",
        "symlinked-frames-directory",
        s,
        REPLAY,
        err(&["frames", "symbolic link"]),
        |i, _| {
            with16(i);
            let d = i.join("rec/frames");
            copy_tree(&d, &i.join("elsewhere"));
            std::fs::remove_dir_all(&d).unwrap();
            std::os::unix::fs::symlink(i.join("elsewhere"), &d).unwrap();
        },
    );
    b.add(
        "frame",
        "stray-uncommitted-position-ignored",
        s,
        REPLAY,
        no_material.clone(),
        |i, _| {
            with16(i);
            write(&i.join("rec/frames/light-03/exp-00.png"), "torn");
        },
    );

    // ---- merged EXR ------------------------------------------------------------------
    let hx = "rec/hdr/light-01.exr";
    b.add("exr", "valid", s, REPLAY, no_material.clone(), |i, _| {
        withhdr(i)
    });
    b.add(
        "exr",
        "size-other-than-header",
        s,
        REPLAY,
        err(&["light-01.exr", "manifest camera"]),
        |i, _| {
            withhdr(i);
            write_hdr_planes(&i.join(hx), 4, 4, &hdr_planes(4, 4));
        },
    );
    b.add(
        "exr",
        "size-larger-than-header",
        s,
        REPLAY,
        err(&["light-01.exr", "manifest camera"]),
        |i, _| {
            withhdr(i);
            write_hdr_planes(&i.join(hx), 64, 32, &hdr_planes(64, 32));
        },
    );
    for (name, val) in [
        ("nan", f32::NAN),
        ("inf", f32::INFINITY),
        ("negative", -1.0),
        ("denormal", 1e-40),
    ] {
        b.add(
            "exr",
            &format!("{name}-marked-valid"),
            s,
            REPLAY,
            err(&["light-01.exr", "marked valid"]),
            move |i, _| {
                withhdr(i);
                let mut p = hdr_planes(8, 4);
                p[1].1[5] = val;
                write_hdr_planes(&i.join(hx), 8, 4, &p);
            },
        );
    }
    b.add(
        "exr",
        "nan-marked-invalid",
        s,
        REPLAY,
        no_material.clone(),
        |i, _| {
            withhdr(i);
            let mut p = hdr_planes(8, 4);
            p[0].1[3] = f32::NAN;
            p[3].1[3] = 0.0;
            write_hdr_planes(&i.join(hx), 8, 4, &p);
        },
    );
    b.add(
        "exr",
        "no-valid-channel",
        s,
        REPLAY,
        no_material.clone(),
        |i, _| {
            withhdr(i);
            let mut p = hdr_planes(8, 4);
            p.pop();
            p[2].1[0] = f32::NAN;
            write_hdr_planes(&i.join(hx), 8, 4, &p);
        },
    );
    b.add(
        "exr",
        "no-rgb",
        s,
        REPLAY,
        err(&["light-01.exr", "R, G and B"]),
        |i, _| {
            withhdr(i);
            write_hdr_planes(&i.join(hx), 8, 4, &[("Y", vec![1.0; 32])]);
        },
    );
    let xlen = read(&rechdr.join("hdr/light-01.exr")).len();
    for cut in [0, 4, 40, xlen / 2, xlen - 4] {
        b.add(
            "exr",
            &format!("truncated-at-{cut}"),
            s,
            REPLAY,
            err(&["light-01.exr"]),
            move |i, _| {
                withhdr(i);
                let t = read(&i.join(hx));
                write(&i.join(hx), &t[..cut]);
            },
        );
    }
    b.add(
        "exr",
        "garbage",
        s,
        REPLAY,
        err(&["light-01.exr"]),
        |i, _| {
            withhdr(i);
            write(
                &i.join(hx),
                vec![0x76, 0x2f, 0x31, 0x01, 2, 0, 0, 0, 0xff, 0xff, 0xff],
            );
        },
    );
    for (name, xmax, ymax) in [
        ("bomb-40000x30000", 39_999i32, 29_999i32),
        ("bomb-i32-max", i32::MAX, i32::MAX),
    ] {
        b.add(
            "exr",
            name,
            s,
            REPLAY,
            err(&["light-01.exr"]),
            move |i, _| {
                withhdr(i);
                let mut t = read(&i.join(hx));
                let key = b"dataWindow\0box2i\0";
                let at = t
                    .windows(key.len())
                    .position(|w| w == key)
                    .expect("dataWindow")
                    + key.len()
                    + 4;
                t[at + 8..at + 12].copy_from_slice(&xmax.to_le_bytes());
                t[at + 12..at + 16].copy_from_slice(&ymax.to_le_bytes());
                write(&i.join(hx), t);
            },
        );
    }
    b.add(
        "exr",
        "fifo",
        s,
        REPLAY,
        err(&["light-01.exr", "FIFO"]),
        |i, _| {
            withhdr(i);
            mkfifo(&i.join(hx));
        },
    );
    b.add(
        "exr",
        "path-of-other-position",
        s,
        REPLAY,
        err(&["positions[1].hdr"]),
        |i, _| {
            withhdr(i);
            edit_json(&i.join("rec"), |v| {
                v["positions"][1]["hdr"] = "hdr/light-00.exr".into()
            });
        },
    );

    // ---- times files (spherefit hdr) -------------------------------------------------
    let hdr_args: &[&str] = &[
        "hdr",
        "--times",
        "{in}/times.txt",
        "--out",
        "{out}/m.exr",
        "{in}/b0.png",
        "{in}/b1.png",
        "{in}/b2.png",
    ];
    b.add(
        "times",
        "valid",
        s,
        hdr_args,
        ok(
            &["merged 3 images"],
            &[],
            &["m.exr", "m.response.csv", "m.response.png"],
        ),
        |i, _| bracket(i),
    );
    b.add(
        "times",
        "valid-linear",
        s,
        &[
            "hdr",
            "--linear",
            "--times",
            "{in}/times.txt",
            "--out",
            "{out}/m.exr",
            "{in}/b0.png",
            "{in}/b1.png",
            "{in}/b2.png",
        ],
        ok(&["linear response"], &[], &["m.exr"]),
        |i, _| bracket(i),
    );
    let times_cases: [(&str, &str, &[&str]); 13] = [
        (
            "missing-time",
            "b0.png 0.25\nb1.png 1\n",
            &["b2.png", "times.txt"],
        ),
        (
            "duplicate-name",
            "b0.png 0.25\nb1.png 1\nb0.png 4\nb2.png 4\n",
            &["times.txt:3"],
        ),
        (
            "not-a-number",
            "b0.png 0.25\nb1.png fast\nb2.png 4\n",
            &["times.txt:2"],
        ),
        ("zero", "b0.png 0\nb1.png 1\nb2.png 4\n", &["times.txt:1"]),
        (
            "negative",
            "b0.png 0.25\nb1.png -1\nb2.png 4\n",
            &["times.txt:2"],
        ),
        (
            "divide-by-zero",
            "b0.png 1/0\nb1.png 1\nb2.png 4\n",
            &["times.txt:1"],
        ),
        ("nan", "b0.png NaN\nb1.png 1\nb2.png 4\n", &["times.txt:1"]),
        ("inf", "b0.png inf\nb1.png 1\nb2.png 4\n", &["times.txt:1"]),
        ("empty", "", &["times.txt", "no exposure times"]),
        (
            "only-comments",
            "# nothing\n\n",
            &["times.txt", "no exposure times"],
        ),
        (
            "no-time-column",
            "b0.png\nb1.png 1\nb2.png 4\n",
            &["times.txt:1"],
        ),
        (
            "huge-exponent",
            "b0.png 1e999\nb1.png 1\nb2.png 4\n",
            &["times.txt:1"],
        ),
        (
            "denormal",
            "b0.png 5e-324\nb1.png 1\nb2.png 4\n",
            &["times.txt:1"],
        ),
    ];
    for (name, text, want) in times_cases {
        b.add("times", name, s, hdr_args, err(want), move |i, _| {
            bracket(i);
            write(&i.join("times.txt"), text);
        });
    }
    b.add(
        "times",
        "not-utf8",
        s,
        hdr_args,
        err(&["times.txt", "UTF-8"]),
        |i, _| {
            bracket(i);
            write(&i.join("times.txt"), [0xc3, 0x28, 0x0a]);
        },
    );
    b.add(
        "times",
        "fifo",
        s,
        hdr_args,
        err(&["times.txt", "FIFO"]),
        |i, _| {
            bracket(i);
            mkfifo(&i.join("times.txt"));
        },
    );
    b.add(
        "times",
        "directory",
        s,
        hdr_args,
        err(&["times.txt", "directory"]),
        |i, _| {
            bracket(i);
            std::fs::remove_file(i.join("times.txt")).unwrap();
            std::fs::create_dir(i.join("times.txt")).unwrap();
        },
    );
    b.add(
        "times",
        "too-large",
        s,
        hdr_args,
        err(&["times.txt", "limit"]),
        |i, _| {
            bracket(i);
            write(&i.join("times.txt"), vec![b'#'; 17 << 20]);
        },
    );
    b.add(
        "times",
        "same-name-twice",
        s,
        &[
            "hdr",
            "--times",
            "{in}/times.txt",
            "--out",
            "{out}/m.exr",
            "{in}/b0.png",
            "{in}/b1.png",
            "{in}/b2.png",
            "{in}/again/b1.png",
        ],
        err(&["b1.png", "same file name"]),
        |i, _| {
            bracket(i);
            std::fs::create_dir_all(i.join("again")).unwrap();
            std::fs::copy(i.join("b2.png"), i.join("again/b1.png")).unwrap();
        },
    );
    b.add(
        "times",
        "out-is-an-input",
        s,
        &[
            "hdr",
            "--times",
            "{in}/times.txt",
            "--out",
            "{in}/b1.png",
            "{in}/b0.png",
            "{in}/b1.png",
            "{in}/b2.png",
        ],
        err(&["--out", "b1.png", "input"]),
        |i, _| bracket(i),
    );
    b.add(
        "times",
        "out-is-the-times-file",
        s,
        &[
            "hdr",
            "--times",
            "{in}/times.txt",
            "--out",
            "{in}/times.txt",
            "{in}/b0.png",
            "{in}/b1.png",
            "{in}/b2.png",
        ],
        err(&["--out", "times.txt"]),
        |i, _| bracket(i),
    );
    b.add(
        "times",
        "response-csv-is-an-input",
        s,
        &[
            "hdr",
            "--times",
            "{in}/times.txt",
            "--out",
            "{in}/x.exr",
            "{in}/b0.png",
            "{in}/b1.png",
            "{in}/x.response.csv",
        ],
        err(&["x.response.csv", "input"]),
        |i, _| {
            bracket(i);
            std::fs::copy(i.join("b2.png"), i.join("x.response.csv")).unwrap();
            let t = String::from_utf8(read(&i.join("times.txt")))
                .unwrap()
                .replace("b2.png", "x.response.csv");
            write(&i.join("times.txt"), t);
        },
    );
    b.add(
        "times",
        "image-sizes-differ",
        s,
        hdr_args,
        err(&["b2.png", "earlier images"]),
        |i, _| {
            bracket(i);
            let img = LdrImage {
                width: 8,
                height: 8,
                channels: 3,
                bit_depth: 8,
                data: vec![9; 192],
            };
            imageio::write_png(&i.join("b2.png"), &img).unwrap();
        },
    );
    b.add(
        "times",
        "16bit-without-linear",
        s,
        hdr_args,
        err(&["b0.png", "--linear"]),
        |i, _| {
            bracket(i);
            for j in 0..3 {
                let img = LdrImage {
                    width: 16,
                    height: 8,
                    channels: 3,
                    bit_depth: 16,
                    data: vec![1000 * (j + 1); 384],
                };
                imageio::write_png(&i.join(format!("b{j}.png")), &img).unwrap();
            }
        },
    );
    b.add(
        "times",
        "image-bomb",
        s,
        hdr_args,
        err(&["b1.png", "PNG header"]),
        |i, _| {
            bracket(i);
            write(&i.join("b1.png"), png_claiming(40000, 30000, 8, 2));
        },
    );
    b.add(
        "times",
        "image-fifo",
        s,
        hdr_args,
        err(&["b1.png", "FIFO"]),
        |i, _| {
            bracket(i);
            mkfifo(&i.join("b1.png"));
        },
    );

    // ---- photometric sets (spherefit fit) --------------------------------------------
    let fit_args: &[&str] = &[
        "fit",
        "--photometric",
        "{in}/set",
        "--out",
        "{out}",
        "--materials",
        "1",
        "--model",
        "lambert",
    ];
    let pm = |i: &Path| photometric(&i.join("set"));
    let pm_text: [(&str, &str, &str, &[&str]); 13] = [
        (
            "names-dotdot",
            "filenames.txt",
            "000.png\n../001.png\n002.png\n",
            &["filenames.txt:2"],
        ),
        (
            "names-absolute",
            "filenames.txt",
            "000.png\n/etc/passwd\n002.png\n",
            &["filenames.txt:2"],
        ),
        (
            "names-missing-file",
            "filenames.txt",
            "000.png\n007.png\n002.png\n",
            &["007.png"],
        ),
        (
            "names-duplicate",
            "filenames.txt",
            "000.png\n001.png\n000.png\n",
            &["filenames.txt:3"],
        ),
        (
            "names-empty",
            "filenames.txt",
            "\n\n",
            &["filenames.txt", "no images"],
        ),
        (
            "rows-fewer",
            "light_directions.txt",
            "0 0 1\n0.6 0 0.8\n",
            &["light_directions.txt", "2 rows"],
        ),
        (
            "direction-not-unit",
            "light_directions.txt",
            "0 0 1\n0.6 0 0.8\n0 3 0.8\n",
            &["light_directions.txt:3"],
        ),
        (
            "direction-nan",
            "light_directions.txt",
            "0 0 1\nnan 0 0.8\n0 0.6 0.8\n",
            &["light_directions.txt:2"],
        ),
        (
            "direction-two-numbers",
            "light_directions.txt",
            "0 0 1\n0.6 0.8\n0 0.6 0.8\n",
            &["light_directions.txt:2"],
        ),
        (
            "intensity-zero",
            "light_intensities.txt",
            "1 1 1\n1 0 1\n1 1 1\n",
            &["light_intensities.txt:2"],
        ),
        (
            "intensity-negative",
            "light_intensities.txt",
            "1 1 1\n1 1 1\n-1 1 1\n",
            &["light_intensities.txt:3"],
        ),
        (
            "intensity-inf",
            "light_intensities.txt",
            "1 1 1\n1 1 1\ninf 1 1\n",
            &["light_intensities.txt:3"],
        ),
        (
            "intensity-word",
            "light_intensities.txt",
            "1 1 1\none 1 1\n1 1 1\n",
            &["light_intensities.txt:2"],
        ),
    ];
    for (name, file, text, want) in pm_text {
        b.add("photometric", name, s, fit_args, err(want), move |i, _| {
            pm(i);
            write(&i.join("set").join(file), text);
        });
    }
    b.add(
        "photometric",
        "valid-but-too-small-for-a-sphere",
        s,
        fit_args,
        // Valid files, but a 16x16 disc is below what sphere detection looks for: the
        // defined result is that error, naming the set.
        err(&["set", "no sphere found"]),
        |i, _| pm(i),
    );
    b.add(
        "photometric",
        "names-fifo",
        s,
        fit_args,
        err(&["filenames.txt", "FIFO"]),
        |i, _| {
            pm(i);
            mkfifo(&i.join("set/filenames.txt"));
        },
    );
    b.add(
        "photometric",
        "image-fifo",
        s,
        fit_args,
        err(&["001.png", "FIFO"]),
        |i, _| {
            pm(i);
            mkfifo(&i.join("set/001.png"));
        },
    );
    b.add(
        "photometric",
        "image-bomb",
        s,
        fit_args,
        err(&["001.png", "PNG header"]),
        |i, _| {
            pm(i);
            write(&i.join("set/001.png"), png_claiming(100000, 100000, 16, 0));
        },
    );
    b.add(
        "photometric",
        "image-size-differs",
        s,
        fit_args,
        err(&["001.png", "16x16"]),
        |i, _| {
            pm(i);
            let img = LdrImage {
                width: 8,
                height: 8,
                channels: 1,
                bit_depth: 16,
                data: vec![9; 64],
            };
            imageio::write_png(&i.join("set/001.png"), &img).unwrap();
        },
    );
    b.add(
        "photometric",
        "mask-size-differs",
        s,
        fit_args,
        err(&["mask.png", "16x16"]),
        |i, _| {
            pm(i);
            let img = LdrImage {
                width: 8,
                height: 8,
                channels: 1,
                bit_depth: 8,
                data: vec![255; 64],
            };
            imageio::write_png(&i.join("set/mask.png"), &img).unwrap();
        },
    );
    b.add(
        "photometric",
        "symlinked-image-directory",
        s,
        fit_args,
        err(&["filenames.txt:1", "symbolic link"]),
        |i, _| {
            pm(i);
            let set = i.join("set");
            std::fs::create_dir_all(i.join("real")).unwrap();
            for k in 0..3 {
                std::fs::rename(
                    set.join(format!("{k:03}.png")),
                    i.join(format!("real/{k:03}.png")),
                )
                .unwrap();
            }
            std::os::unix::fs::symlink(i.join("real"), set.join("img")).unwrap();
            write(
                &set.join("filenames.txt"),
                "img/000.png\nimg/001.png\nimg/002.png\n",
            );
        },
    );

    // ---- rig configs (spherefit-rig --config) -----------------------------------------
    let rig: &[&str] = &["--config", "{in}/rig.toml"];
    let r16c = rec16.clone();
    let rig_in = move |i: &Path, o: &Path, edit: &dyn Fn(String) -> String| {
        copy_tree(&r16c, &i.join("rec"));
        write(&i.join("rig.toml"), edit(rig_toml(i, o)));
    };
    b.add(
        "rig-config",
        "valid-ends-at-the-arm",
        Tool::Rig,
        rig,
        err(&["spherefit-corpus-tty"]),
        |i, o| rig_in(i, o, &|t| t),
    );
    let rig_cases: Vec<(&str, TextEdit, Vec<&str>)> = vec![
        (
            "syntax",
            Box::new(|t| t.replace("[arm]", "[arm")),
            vec!["rig.toml:"],
        ),
        (
            "unknown-key",
            Box::new(|t| t.replace("baud =", "buad =")),
            vec!["rig.toml:", "buad"],
        ),
        (
            "wrong-type",
            Box::new(|t| t.replace("baud = 115200", "baud = \"fast\"")),
            vec!["rig.toml:"],
        ),
        (
            "no-arm",
            Box::new(|t| t.replace("grbl = \"/nonexistent/spherefit-corpus-tty\"\n", "")),
            vec!["rig.toml", "arm"],
        ),
        (
            "baud-zero",
            Box::new(|t| t.replace("baud = 115200", "baud = 0")),
            vec!["rig.toml", "arm.baud"],
        ),
        (
            "positions-empty",
            Box::new(|t| t.replace("positions = [0.0, 20.0, 40.0]", "positions = []")),
            vec!["rig.toml", "session.positions"],
        ),
        (
            "positions-duplicate",
            Box::new(|t| {
                t.replace(
                    "positions = [0.0, 20.0, 40.0]",
                    "positions = [0.0, 20.0, 0.0]",
                )
            }),
            vec!["rig.toml", "session.positions"],
        ),
        (
            "positions-nan",
            Box::new(|t| {
                t.replace(
                    "positions = [0.0, 20.0, 40.0]",
                    "positions = [0.0, nan, 40.0]",
                )
            }),
            vec!["rig.toml", "session.positions"],
        ),
        (
            "exposure-zero",
            Box::new(|t| t.replace("exposures_s = [0.25, 1.0, 4.0]", "exposures_s = [0.0, 1.0]")),
            vec!["rig.toml", "session.exposures_s"],
        ),
        (
            "exposure-denormal",
            Box::new(|t| {
                t.replace(
                    "exposures_s = [0.25, 1.0, 4.0]",
                    "exposures_s = [5e-324, 1.0]",
                )
            }),
            vec!["rig.toml", "session.exposures_s"],
        ),
        (
            "exposure-inf",
            Box::new(|t| t.replace("exposures_s = [0.25, 1.0, 4.0]", "exposures_s = [inf, 1.0]")),
            vec!["rig.toml", "session.exposures_s"],
        ),
        (
            "card-normal-zero",
            Box::new(|t| {
                t + "card = { center = [0.0, -90.0, -1500.0], normal = [0.0, 0.0, 0.0], size = 60.0 }\n"
            }),
            vec!["rig.toml", "geometry.card.normal"],
        ),
        (
            "target-radius-negative",
            Box::new(|t| t.replace("target_radius_mm = 25.0", "target_radius_mm = -25.0")),
            vec!["rig.toml", "geometry.target_radius_mm"],
        ),
        (
            "feed-negative",
            Box::new(|t| t.replace("units = \"deg\"", "units = \"deg\"\nfeed = -5.0")),
            vec!["rig.toml", "arm.feed"],
        ),
        (
            "units-unknown",
            Box::new(|t| t.replace("units = \"deg\"", "units = \"furlong\"")),
            vec!["rig.toml:"],
        ),
        (
            "comment-with-replacement-char",
            Box::new(|t| t.replace("[camera]", "[camera]\n# \u{fffd}")),
            vec![],
        ),
    ];
    for (name, f, want) in rig_cases {
        let rig_in = rig_in.clone();
        let expect = if want.is_empty() {
            // A replacement character is valid UTF-8: the valid config's outcome.
            err(&["spherefit-corpus-tty"])
        } else {
            err(&want)
        };
        b.add("rig-config", name, Tool::Rig, rig, expect, move |i, o| {
            rig_in(i, o, &*f)
        });
    }
    b.add(
        "rig-config",
        "bytes-not-utf8",
        Tool::Rig,
        rig,
        err(&["rig.toml", "UTF-8"]),
        |i, _| {
            write(&i.join("rig.toml"), [b'[', 0xff, b']']);
        },
    );
    b.add(
        "rig-config",
        "fifo",
        Tool::Rig,
        rig,
        err(&["rig.toml", "FIFO"]),
        |i, _| mkfifo(&i.join("rig.toml")),
    );
    b.add(
        "rig-config",
        "directory",
        Tool::Rig,
        rig,
        err(&["rig.toml", "directory"]),
        |i, _| {
            std::fs::create_dir(i.join("rig.toml")).unwrap();
        },
    );
    b.add(
        "rig-config",
        "too-large",
        Tool::Rig,
        rig,
        err(&["rig.toml", "limit"]),
        |i, _| {
            write(&i.join("rig.toml"), vec![b'#'; 17 << 20]);
        },
    );
    b.add(
        "rig-config",
        "missing",
        Tool::Rig,
        rig,
        err(&["rig.toml"]),
        |_, _| {},
    );

    // ---- calibration files (spherefit replay --calib) ---------------------------------
    let calib_args: &[&str] = &[
        "replay",
        "{in}/rec",
        "--out",
        "{out}",
        "--calib",
        "{in}/calib.yml",
    ];
    b.add(
        "calibration",
        "valid",
        s,
        calib_args,
        ok(
            &["intrinsics from", "no material was made"],
            &["material.json"],
            &[],
        ),
        |i, _| {
            with16(i);
            write(&i.join("calib.yml"), calib_yaml(16, 4, "100.", ""));
        },
    );
    let calib_cases: [(&str, String, &[&str]); 10] = [
        ("focal-negative", calib_yaml(16, 4, "-100.", ""), &["calib.yml", "focal"]),
        ("focal-nan", calib_yaml(16, 4, "nan", ""), &["calib.yml"]),
        ("focal-word", calib_yaml(16, 4, "abc", ""), &["calib.yml"]),
        ("size-mismatch", calib_yaml(640, 480, "100.", ""), &["calib.yml", "640x480"]),
        ("skew", calib_yaml(16, 4, "100.", "").replace("100., 0., 8.", "100., 5., 8."), &["calib.yml", "skew"]),
        ("dist-7-terms", calib_yaml(16, 4, "100.", ", 0., 0.").replace("cols: 5", "cols: 7"), &["calib.yml", "distortion_coefficients"]),
        ("rows-cols-mismatch", calib_yaml(16, 4, "100.", "").replace("rows: 3", "rows: 4"), &["calib.yml", "camera_matrix"]),
        ("no-camera-matrix", calib_yaml(16, 4, "100.", "").replace("camera_matrix", "camera_matrx"), &["calib.yml", "camera_matrix"]),
        ("width-only", calib_yaml(16, 4, "100.", "").replace("image_height: 4\n", ""), &["calib.yml", "image_height"]),
        ("json-rows-huge", "{\"camera_matrix\": {\"rows\": 4294967296, \"cols\": 4294967296, \"data\": [1]}, \"distortion_coefficients\": {\"rows\": 1, \"cols\": 5, \"data\": [0,0,0,0,0]}}".to_string(), &["calib.yml", "camera_matrix"]),
    ];
    for (name, text, want) in calib_cases {
        b.add(
            "calibration",
            name,
            s,
            calib_args,
            err(want),
            move |i, _| {
                with16(i);
                write(&i.join("calib.yml"), &text);
            },
        );
    }
    b.add(
        "calibration",
        "json-not-json",
        s,
        calib_args,
        err(&["calib.yml", "JSON"]),
        |i, _| {
            with16(i);
            write(&i.join("calib.yml"), "{ \"camera_matrix\": ");
        },
    );
    b.add(
        "calibration",
        "fifo",
        s,
        calib_args,
        err(&["calib.yml", "FIFO"]),
        |i, _| {
            with16(i);
            mkfifo(&i.join("calib.yml"));
        },
    );
    b.add(
        "calibration",
        "empty",
        s,
        calib_args,
        err(&["calib.yml"]),
        |i, _| {
            with16(i);
            write(&i.join("calib.yml"), "");
        },
    );
    b.cases
}

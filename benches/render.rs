//! Ray-tracing engine throughput (issue 9's speed figure): the Utah teapot refined to at
//! least 100k triangles, 1920×1080 at one sample per pixel, two point lights with shadow
//! rays, a Lambertian shader. Prints the triangle count, BVH build time, render time and
//! rays/s (primary + shadow), and, from the same run, two baselines: the same render on one
//! thread (the parallel speed-up) and a brute-force tracer (every ray against every
//! triangle) on a small frame of the same view, whose image must equal the BVH's bit for
//! bit. Not a test: run `cargo bench -p spherefit-host --bench render`.
//!
//! `SPHEREFIT_RENDER_PNG=FILE` also writes the 1080p render, tone-mapped, for a look.

use std::time::{Duration, Instant};

use spherefit_host::render::camera::View;
use spherefit_host::render::mesh::{Builtin, SCENE_RADIUS_MM};
use spherefit_host::render::trace::{
    render, Image, Incident, PointLight, RenderOptions, Scene, Shader, ShadingPoint,
};

const WIDTH: u32 = 1920;
const HEIGHT: u32 = 1080;
const MIN_TRIANGLES: usize = 100_000;
/// The brute-force frame: the same view at 1/60 of the size in each direction.
const SMALL: (u32, u32) = (32, 18);
const RUNS: usize = 3;

struct Lambert;

impl Shader for Lambert {
    type Surface = ();
    fn surface(&self, _: &ShadingPoint) -> Option<()> {
        Some(())
    }
    fn shade(&self, p: &ShadingPoint, _: &(), l: &Incident) -> [f64; 3] {
        let cos = (p.normal[0] * l.direction[0]
            + p.normal[1] * l.direction[1]
            + p.normal[2] * l.direction[2])
            .max(0.0);
        let e = 0.8 / std::f64::consts::PI * cos / (l.distance * l.distance);
        l.intensity.map(|i| i * e)
    }
}

fn best_of<T>(runs: usize, mut f: impl FnMut() -> T) -> (Duration, T) {
    let mut best = None;
    let mut out = None;
    for _ in 0..runs {
        let start = Instant::now();
        let value = f();
        let elapsed = start.elapsed();
        if best.is_none_or(|b| elapsed < b) {
            best = Some(elapsed);
        }
        out = Some(value);
    }
    (best.unwrap(), out.unwrap())
}

fn rays(image: &Image) -> u64 {
    image.rays.primary + image.rays.shadow
}

fn view(width: u32, height: u32) -> View {
    View::look_at(
        [60.0, 140.0, 330.0],
        [0.0, -5.0, 0.0],
        [0.0, 1.0, 0.0],
        42.0,
        width,
        height,
    )
    .expect("a valid view")
}

fn write_png(path: &str, image: &Image) {
    let peak = image
        .rgb
        .iter()
        .flatten()
        .fold(0.0f32, |m, c| m.max(*c))
        .max(f32::MIN_POSITIVE);
    let mut bytes = Vec::with_capacity(image.rgb.len() * 3);
    for c in &image.rgb {
        for v in c {
            let x = (v / peak).clamp(0.0, 1.0);
            let srgb = if x <= 0.003_130_8 {
                12.92 * x
            } else {
                1.055 * x.powf(1.0 / 2.4) - 0.055
            };
            bytes.push((srgb * 255.0 + 0.5) as u8);
        }
    }
    let file = std::fs::File::create(path).expect("create the PNG");
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), image.width, image.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()
        .and_then(|mut w| w.write_image_data(&bytes))
        .expect("write the PNG");
    println!("wrote {path}");
}

fn main() {
    let mut mesh = Builtin::Teapot.mesh(MIN_TRIANGLES);
    mesh.normalize(SCENE_RADIUS_MM)
        .expect("the teapot has extent");
    let triangles = mesh.triangles().len();
    let (build, scene) = best_of(RUNS, || Scene::new(mesh.clone()));
    let lights = [
        PointLight::new([250.0, 400.0, 300.0], [4.0e5, 3.8e5, 3.4e5]).expect("finite"),
        PointLight::new([-350.0, 150.0, 200.0], [1.2e5, 1.4e5, 1.8e5]).expect("finite"),
    ];
    let options = RenderOptions::default();
    let threads = rayon::current_num_threads();
    println!(
        "teapot: {triangles} triangles, BVH {} nodes, built in {:.1} ms (best of {RUNS})",
        scene.bvh().node_count(),
        build.as_secs_f64() * 1e3
    );

    let full = view(WIDTH, HEIGHT);
    let (t_all, image) = best_of(RUNS, || render(&scene, &lights, &full, &Lambert, &options));
    let n = rays(&image);
    let covered = image.coverage.iter().filter(|c| **c > 0.0).count();
    println!(
        "{WIDTH}x{HEIGHT}, 2 lights, shadows: {} primary + {} shadow rays = {n} \
         ({covered} pixels on the teapot)",
        image.rays.primary, image.rays.shadow
    );
    println!(
        "render, {threads} threads: {:.3} s, {:.2} Mrays/s (best of {RUNS})",
        t_all.as_secs_f64(),
        n as f64 / t_all.as_secs_f64() / 1e6
    );

    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool");
    let (t_one, single) = best_of(RUNS, || {
        one.install(|| render(&scene, &lights, &full, &Lambert, &options))
    });
    println!(
        "render, 1 thread:  {:.3} s, {:.2} Mrays/s; speed-up {:.2}x on {threads} threads; \
         same bits: {}",
        t_one.as_secs_f64(),
        n as f64 / t_one.as_secs_f64() / 1e6,
        t_one.as_secs_f64() / t_all.as_secs_f64(),
        single == image
    );

    let small = view(SMALL.0, SMALL.1);
    let brute = Scene::brute_force(mesh);
    let (t_bvh_small, small_bvh) =
        best_of(RUNS, || render(&scene, &lights, &small, &Lambert, &options));
    let (t_brute, small_brute) = best_of(1, || render(&brute, &lights, &small, &Lambert, &options));
    let (r_bvh, r_brute) = (
        rays(&small_bvh) as f64 / t_bvh_small.as_secs_f64(),
        rays(&small_brute) as f64 / t_brute.as_secs_f64(),
    );
    println!(
        "{}x{} frame, brute force: {} rays in {:.3} s, {:.0} rays/s; BVH {:.2} Mrays/s = \
         {:.0}x brute force; same image: {}",
        SMALL.0,
        SMALL.1,
        rays(&small_brute),
        t_brute.as_secs_f64(),
        r_brute,
        r_bvh / 1e6,
        r_bvh / r_brute,
        small_bvh == small_brute
    );
    if let Ok(path) = std::env::var("SPHEREFIT_RENDER_PNG") {
        write_png(&path, &image);
    }
}

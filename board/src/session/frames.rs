//! What the pipeline keeps of each light's merged HDR frame: the whole frame until the
//! layout is known, then only the regions the lights stage, the fit and the masks read
//! (issue 12 item 1: a 1280×960 f32 frame is 15 MiB; the regions are a fraction of it).
//!
//! The regions are cut from the layout of the time, each grown by [`CROP_MARGIN_PX`], so a
//! later layout that moved by less than the margin reads the same pixels from the parts as
//! from the whole frame (bit for bit: the parts are copies). A layout that moved further
//! needs pixels that were not kept: the reads say so ([`HdrPixels::get`] returns `None`;
//! the lights stage returns [`spherefit::lights::LightError::NotHeld`], the pipeline
//! [`crate::session::SessionError::NotKept`]); nothing is ever read as "invalid" instead.
//!
//! | region                 | why                                   | kept            |
//! |------------------------|---------------------------------------|-----------------|
//! | target circle's box    | fit samples, `held_out`, masks        | f32 RGB + valid |
//! | each ball circle's box | highlights (channel mean only)        | f32 mean + valid|
//! | gray card rectangle    | light intensity                       | f32 RGB + valid |

use spherefit::image::{channel_mean, HdrPixels};
use spherefit::HdrImage;

use crate::session::Layout;

/// Pixels kept around every region beyond what the layout of the time reads: how far a
/// later layout may move (centre plus radius, in pixels) and still be served from the
/// parts. On `stripes` 1280×960 at 7, 14 and 28 lights (every position rebuilds there) no
/// rebuild needed pixels beyond it; how much of it they used was not measured.
pub const CROP_MARGIN_PX: f64 = 8.0;

/// One light's merged HDR as kept: whole, or the parts of it a layout reads.
#[derive(Debug, Clone, PartialEq)]
pub struct LightFrame {
    width: u32,
    height: u32,
    kept: Kept,
}

#[derive(Debug, Clone, PartialEq)]
enum Kept {
    Whole(HdrImage),
    Parts(Vec<Part>),
}

/// A rectangle `[x0, y0, x1, y1)` of the frame, row-major inside it.
#[derive(Debug, Clone, PartialEq)]
struct Part {
    rect: [u32; 4],
    data: PartData,
}

#[derive(Debug, Clone, PartialEq)]
enum PartData {
    Rgb {
        rgb: Vec<[f32; 3]>,
        valid: Vec<bool>,
    },
    /// The channel mean only ([`channel_mean`]): all the highlight search reads.
    Mean { mean: Vec<f32>, valid: Vec<bool> },
}

impl Part {
    fn index(&self, x: u32, y: u32) -> Option<usize> {
        let [x0, y0, x1, y1] = self.rect;
        (x >= x0 && x < x1 && y >= y0 && y < y1)
            .then(|| (y - y0) as usize * (x1 - x0) as usize + (x - x0) as usize)
    }
}

/// What a region must keep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Need {
    Rgb,
    Mean,
}

/// The rectangles (clamped to the frame) that `layout` reads, grown by `margin` pixels.
fn regions(layout: &Layout, margin: f64, width: u32, height: u32) -> Vec<([u32; 4], Need)> {
    let clamp = |v: f64, hi: u32| v.clamp(0.0, hi as f64) as u32;
    let circle_box = |c: &spherefit::geometry::Circle| {
        [
            clamp((c.cx - c.r - margin).floor(), width),
            clamp((c.cy - c.r - margin).floor(), height),
            clamp((c.cx + c.r + margin).ceil(), width),
            clamp((c.cy + c.r + margin).ceil(), height),
        ]
    };
    let mut out = vec![(circle_box(&layout.target_circle), Need::Rgb)];
    out.extend(
        layout
            .ball_circles
            .iter()
            .map(|b| (circle_box(b), Need::Mean)),
    );
    if let Some(card) = &layout.card {
        let [x0, y0, x1, y1] = card.rect.map(f64::from);
        out.push((
            [
                clamp((x0 - margin).floor(), width),
                clamp((y0 - margin).floor(), height),
                clamp((x1 + margin).ceil(), width),
                clamp((y1 + margin).ceil(), height),
            ],
            Need::Rgb,
        ));
    }
    out.retain(|(r, _)| r[2] > r[0] && r[3] > r[1]);
    out
}

impl LightFrame {
    /// A frame kept whole (the layout is not known yet).
    pub fn whole(image: HdrImage) -> Self {
        LightFrame {
            width: image.width,
            height: image.height,
            kept: Kept::Whole(image),
        }
    }

    /// The whole frame, while it is kept whole.
    pub fn as_whole(&self) -> Option<&HdrImage> {
        match &self.kept {
            Kept::Whole(img) => Some(img),
            Kept::Parts(_) => None,
        }
    }

    /// Keeps only the regions `layout` reads, grown by [`CROP_MARGIN_PX`]; a frame already
    /// cropped stays as it is (what was dropped cannot come back).
    pub fn crop(&mut self, layout: &Layout) {
        let Kept::Whole(img) = &self.kept else {
            return;
        };
        let parts = regions(layout, CROP_MARGIN_PX, self.width, self.height)
            .into_iter()
            .map(|(rect, need)| {
                let [x0, y0, x1, y1] = rect;
                let w = img.width as usize;
                let idx = (y0..y1)
                    .flat_map(|y| (x0..x1).map(move |x| y as usize * w + x as usize))
                    .collect::<Vec<_>>();
                let valid = idx.iter().map(|&i| img.valid[i]).collect();
                let data = match need {
                    Need::Rgb => PartData::Rgb {
                        rgb: idx.iter().map(|&i| img.rgb[i]).collect(),
                        valid,
                    },
                    Need::Mean => PartData::Mean {
                        mean: idx.iter().map(|&i| channel_mean(img.rgb[i])).collect(),
                        valid,
                    },
                };
                Part { rect, data }
            })
            .collect();
        self.kept = Kept::Parts(parts);
    }

    /// Heap bytes of the pixels kept.
    pub fn bytes(&self) -> usize {
        match &self.kept {
            Kept::Whole(img) => img.pixels() * 13,
            Kept::Parts(parts) => parts
                .iter()
                .map(|p| match &p.data {
                    PartData::Rgb { valid, .. } => valid.len() * 13,
                    PartData::Mean { valid, .. } => valid.len() * 5,
                })
                .sum(),
        }
    }

    /// Radiance and validity at the row-major frame indices `pixels` (the fit's points),
    /// or `None` if one of them is not kept.
    pub fn samples(&self, pixels: &[u32]) -> Option<(Vec<[f32; 3]>, Vec<bool>)> {
        let w = self.width;
        let (mut obs, mut valid) = (Vec::with_capacity(pixels.len()), Vec::new());
        valid.reserve(pixels.len());
        for &p in pixels {
            let (c, v) = self.get(p % w, p / w)?;
            obs.push(c);
            valid.push(v);
        }
        Some((obs, valid))
    }
}

impl HdrPixels for LightFrame {
    fn frame_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn get(&self, x: u32, y: u32) -> Option<([f32; 3], bool)> {
        match &self.kept {
            Kept::Whole(img) => img.get(x, y),
            Kept::Parts(parts) => parts.iter().find_map(|p| match &p.data {
                PartData::Rgb { rgb, valid } => p.index(x, y).map(|i| (rgb[i], valid[i])),
                PartData::Mean { .. } => None,
            }),
        }
    }

    fn mean(&self, x: u32, y: u32) -> Option<(f32, bool)> {
        match &self.kept {
            Kept::Whole(img) => img.mean(x, y),
            Kept::Parts(parts) => parts.iter().find_map(|p| {
                let i = p.index(x, y)?;
                Some(match &p.data {
                    PartData::Rgb { rgb, valid } => (channel_mean(rgb[i]), valid[i]),
                    PartData::Mean { mean, valid } => (mean[i], valid[i]),
                })
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use spherefit::geometry::{sphere_from_circle, Camera, Circle};

    fn layout() -> Layout {
        let camera = Camera::Orthographic;
        let c = |cx, cy, r| Circle { cx, cy, r };
        let (t, balls) = (
            c(30.0, 30.0, 12.0),
            vec![c(70.0, 10.0, 5.0), c(70.0, 30.0, 5.0), c(70.0, 50.0, 5.0)],
        );
        Layout {
            camera,
            target: sphere_from_circle(&camera, &t, 1.0),
            target_circle: t,
            balls: balls
                .iter()
                .map(|b| sphere_from_circle(&camera, b, 1.0))
                .collect(),
            ball_circles: balls,
            card: None,
        }
    }

    /// Deterministic radiance with some invalid pixels.
    fn image() -> HdrImage {
        let (w, h) = (100u32, 64u32);
        let mut img = HdrImage::new(w, h);
        let mut s = 0x9e37_79b9u32;
        for i in 0..img.pixels() {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            img.rgb[i] = [s as f32 / 1e9, (s >> 8) as f32 / 1e7, (s % 1000) as f32];
            img.valid[i] = s % 7 != 0;
        }
        img
    }

    #[test]
    fn a_cropped_frame_reads_like_the_whole_one_inside_its_regions_and_refuses_outside() {
        let img = image();
        let mut f = LightFrame::whole(img.clone());
        let l = layout();
        f.crop(&l);
        assert!(f.as_whole().is_none());
        assert!(f.bytes() < img.pixels() * 13 / 2, "{} bytes", f.bytes());
        // Every pixel the layout reads, and the margin around it: the same bits.
        let m = CROP_MARGIN_PX as u32;
        for y in 30 - 12 - m..30 + 12 + m {
            for x in 30 - 12 - m..30 + 12 + m {
                assert_eq!(f.get(x, y), img.get(x, y), "target ({x}, {y})");
            }
        }
        for y in 0..50 + 5 + m {
            for x in 70 - 5 - m..70 + 5 + m {
                assert_eq!(f.mean(x, y), img.mean(x, y), "ball ({x}, {y})");
            }
        }
        // Past the margin nothing is made up; balls keep no RGB.
        assert_eq!(f.get(30 + 12 + m + 1, 30), None);
        assert_eq!(f.get(70, 30), None);
        assert_eq!(f.mean(99, 63), None);
        // A second crop changes nothing.
        let before = f.clone();
        f.crop(&l);
        assert_eq!(f, before);
    }

    /// A layout that moved further than the margin needs pixels that were not kept: every
    /// reader says so instead of reading them as invalid.
    #[test]
    fn a_layout_moved_past_the_margin_is_refused_not_read_as_invalid() {
        let img = image();
        let mut f = LightFrame::whole(img);
        f.crop(&layout());
        let mut moved = layout();
        let shift = 2.0 * CROP_MARGIN_PX;
        for c in moved
            .ball_circles
            .iter_mut()
            .chain(std::iter::once(&mut moved.target_circle))
        {
            c.cx += shift;
        }
        let camera = moved.camera;
        moved.target = sphere_from_circle(&camera, &moved.target_circle, 1.0);
        moved.balls = moved
            .ball_circles
            .iter()
            .map(|b| sphere_from_circle(&camera, b, 1.0))
            .collect();
        assert_eq!(moved.light(&f), Err(spherefit::lights::LightError::NotHeld));
        let (pixels, _) = moved.surface_points(100, 64);
        assert!(f.samples(&pixels).is_none());
        let light = spherefit::geometry::LightSource::Directional {
            direction: [0.0, 0.0, 1.0],
            irradiance: [1.0; 3],
        };
        assert!(
            spherefit::geometry::masks(&f, &camera, &moved.target, &light, 0.05, 0.0).is_none()
        );
        // The layout it was cropped on reads everything it needs.
        let (pixels, _) = layout().surface_points(100, 64);
        assert!(f.samples(&pixels).is_some());
        assert!(
            spherefit::geometry::masks(&f, &camera, &layout().target, &light, 0.05, 0.0).is_some()
        );
    }
}

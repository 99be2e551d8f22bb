//! Pixel masks: why a pixel is left out of the fit, binary-mask edges and components.

use alloc::vec;
use alloc::vec::Vec;

use super::{surface, Camera, LightSource, Sphere};
use crate::image::HdrPixels;
use crate::linalg::dot;

/// Per-pixel reasons a pixel is left out of the fit, as bit flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PixelMask(pub u8);

impl PixelMask {
    /// Not on the sphere.
    pub const BACKGROUND: u8 = 1;
    /// Attached shadow: n·l ≤ ε.
    pub const SHADOW: u8 = 2;
    /// Clipped (invalid after the HDR merge, or at the sensor's top code).
    pub const CLIPPED: u8 = 4;
    /// Below the usable signal level.
    pub const DARK: u8 = 8;
    /// True if no flag is set (the pixel is usable).
    pub fn usable(self) -> bool {
        self.0 == 0
    }
    /// True if `flag` is set.
    pub fn has(self, flag: u8) -> bool {
        self.0 & flag != 0
    }
}

/// Masks one HDR image of `sphere` lit by `light`: background (ray misses the sphere),
/// attached shadow (n·l ≤ `shadow_eps`, l from [`LightSource::toward`]; only the light's
/// direction or position matters), clipped (invalid pixel), dark (luminance below `dark`).
/// Row-major, one [`PixelMask`] per pixel of the frame. Only pixels whose ray hits the
/// sphere are read, so `image` may be a part of the frame that holds the sphere
/// ([`HdrPixels`]); `None` if it does not hold one of them.
pub fn masks<P: HdrPixels + ?Sized>(
    image: &P,
    camera: &Camera,
    sphere: &Sphere,
    light: &LightSource,
    shadow_eps: f64,
    dark: f32,
) -> Option<Vec<PixelMask>> {
    let (width, height) = image.frame_size();
    let w = width as usize;
    let mut out = vec![PixelMask::default(); w * height as usize];
    for (i, m) in out.iter_mut().enumerate() {
        let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        let Some(hit) = surface(camera, sphere, x, y) else {
            m.0 |= PixelMask::BACKGROUND;
            continue;
        };
        if dot(hit.normal, light.toward(hit.point)) <= shadow_eps {
            m.0 |= PixelMask::SHADOW;
        }
        let (mean, valid) = image.mean((i % w) as u32, (i / w) as u32)?;
        if !valid {
            m.0 |= PixelMask::CLIPPED;
        } else if mean < dark {
            m.0 |= PixelMask::DARK;
        }
    }
    Some(out)
}

/// Sub-pixel boundary points of a binary mask (row-major, `width × height`): the midpoint
/// between the centres of every 4-neighbour pair with one pixel in and one out.
pub fn mask_edge_points(mask: &[bool], width: u32, height: u32) -> Vec<[f64; 2]> {
    let (w, h) = (width as usize, height as usize);
    let mut pts = Vec::new();
    if mask.len() != w * h {
        return pts;
    }
    for y in 0..h {
        for x in 0..w {
            let m = mask[y * w + x];
            if x + 1 < w && mask[y * w + x + 1] != m {
                pts.push([x as f64 + 1.0, y as f64 + 0.5]);
            }
            if y + 1 < h && mask[(y + 1) * w + x] != m {
                pts.push([x as f64 + 0.5, y as f64 + 1.0]);
            }
        }
    }
    pts
}

/// Labels 4-connected components of `mask`; returns one label per pixel (0 = outside)
/// and the pixel count per label (index 0 unused).
pub fn components(mask: &[bool], width: u32, height: u32) -> (Vec<u32>, Vec<usize>) {
    let (w, h) = (width as usize, height as usize);
    let mut label = vec![0u32; w * h];
    let mut sizes = vec![0usize];
    let mut stack = Vec::new();
    for start in 0..(w * h).min(mask.len()) {
        if !mask[start] || label[start] != 0 {
            continue;
        }
        let id = sizes.len() as u32;
        sizes.push(0);
        label[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            sizes[id as usize] += 1;
            let mut visit = |j: usize| {
                if mask[j] && label[j] == 0 {
                    label[j] = id;
                    stack.push(j);
                }
            };
            neighbours4(i, w, h).for_each(&mut visit);
        }
    }
    (label, sizes)
}
/// The 4-neighbours of pixel `i` of a row-major `w × h` grid that lie inside it, in the
/// order left, right, up, down.
pub(crate) fn neighbours4(i: usize, w: usize, h: usize) -> impl Iterator<Item = usize> {
    let (x, y) = (i % w, i / w);
    [
        (x > 0).then(|| i - 1),
        (x + 1 < w).then(|| i + 1),
        (y > 0).then(|| i - w),
        (y + 1 < h).then(|| i + w),
    ]
    .into_iter()
    .flatten()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{sphere_from_circle, Circle};
    use crate::image::HdrImage;

    #[test]
    fn masks_flag_each_reason() {
        let cam = Camera::Orthographic;
        let circle = Circle {
            cx: 10.0,
            cy: 10.0,
            r: 6.0,
        };
        let s = sphere_from_circle(&cam, &circle, 1.0);
        let mut img = HdrImage::new(20, 20);
        for i in 0..400 {
            img.rgb[i] = [1.0; 3];
            img.valid[i] = true;
        }
        let at = |x: usize, y: usize| y * 20 + x;
        img.valid[at(10, 10)] = false; // clipped centre
        img.rgb[at(11, 10)] = [0.001; 3]; // dark
                                          // Light from +x: the −x half of the sphere is in attached shadow.
        let m = masks(
            &img,
            &cam,
            &s,
            &LightSource::Directional {
                direction: [1.0, 0.0, 0.0],
                irradiance: [1.0; 3],
            },
            0.05,
            0.01,
        )
        .expect("a whole image holds every pixel");
        assert!(m[at(0, 0)].has(PixelMask::BACKGROUND));
        assert!(m[at(10, 10)].has(PixelMask::CLIPPED));
        assert!(m[at(11, 10)].has(PixelMask::DARK) && !m[at(11, 10)].has(PixelMask::SHADOW));
        assert!(m[at(6, 10)].has(PixelMask::SHADOW));
        assert!(m[at(13, 9)].usable());
    }

    #[test]
    fn neighbours_stay_inside_the_grid() {
        let n = |i| neighbours4(i, 3, 2).collect::<Vec<_>>();
        assert_eq!(n(0), [1, 3]);
        assert_eq!(n(4), [3, 5, 1]);
        assert_eq!(n(5), [4, 2]);
        let (label, sizes) = components(&[true, false, true, true, true, false], 3, 2);
        assert_eq!(label, [1, 0, 2, 1, 1, 0]);
        assert_eq!(sizes, [0, 3, 1]);
    }
}

//! `SynthCamera`: a camera that renders each frame on demand: the scene lit from where the
//! virtual arm's light actually is when the exposure begins ([`LightTrack::position_at`]:
//! moving, still swinging, or at rest), exposed for the requested time through the scene's
//! response with its noise, quantisation and clipping ([`expose`], as `spherefit synth`).
//!
//! The [`Camera`] contract: frames are exposed after [`Camera::begin_position`], and no
//! exposure begins before the arm's `settled_at` (the camera waits for it, as a V4L2
//! camera's gate drops the frames until then). Frame `j` of position `k` draws its noise
//! from [`frame_seed`]`(scene.seed, k, j)`, so a resumed session continues the same noise,
//! and a plan of the scene's own positions and bracket gives `spherefit synth`'s frames.
//!
//! Cost: the scene's primary rays are cast once ([`Stage::new`]); each new light position
//! is one shading pass ([`Stage::radiance`], kept while the light stands still), each frame
//! one exposure pass. Frame timestamps are the clock's time at the start of the exposure,
//! in µs; a capture takes the exposure time on the clock.

use std::time::Duration;

use super::render::{expose, frame_seed, light_at, Response, Stage};
use super::{camera_info, Scene, SynthError};
use crate::clock::Clock;
use crate::device::{Camera, CameraInfo, DeviceError, Frame, FrameData, LightTrack};
use spherefit::HdrImage;

/// The synthetic camera (see the module doc).
#[derive(Debug)]
pub struct SynthCamera<C> {
    scene: Scene,
    stage: Stage,
    response: Response,
    track: LightTrack,
    clock: C,
    exposure_s: f64,
    /// The position in flight and the captures made in it.
    position: Option<(usize, usize)>,
    settled_at: Option<Duration>,
    sequence: u64,
    /// The radiance of the last light position rendered (the angle's bits).
    lit: Option<(u64, HdrImage)>,
}

/// Longest exposure the synthetic camera accepts, seconds.
pub const MAX_EXPOSURE_S: f64 = 60.0;

impl<C: Clock> SynthCamera<C> {
    /// A camera looking at `scene` (validated here), lit by the light on `track`.
    pub fn new(scene: Scene, track: LightTrack, clock: C) -> Result<Self, SynthError> {
        scene.validate().map_err(SynthError::Scene)?;
        let stage = Stage::new(&scene);
        let response = Response::of(&scene.response);
        Ok(SynthCamera {
            exposure_s: scene.exposures.shortest_s,
            scene,
            stage,
            response,
            track,
            clock,
            position: None,
            settled_at: None,
            sequence: 0,
            lit: None,
        })
    }

    /// The scene it shows.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Renders the radiance with the light at `deg` into `lit`, unless it is there.
    fn render_at(&mut self, deg: f64) {
        if self
            .lit
            .as_ref()
            .is_none_or(|(bits, _)| *bits != deg.to_bits())
        {
            let (img, _) = self.stage.radiance(&light_at(&self.scene, deg));
            self.lit = Some((deg.to_bits(), img));
        }
    }
}

impl<C: Clock> Camera for SynthCamera<C> {
    fn info(&self) -> CameraInfo {
        camera_info(&self.scene)
    }

    fn begin_position(
        &mut self,
        k: usize,
        _commanded: f64,
        settled_at: Option<Duration>,
    ) -> Result<(), DeviceError> {
        // The light is wherever the arm put it, not where it was told to go.
        self.position = Some((k, 0));
        self.settled_at = settled_at;
        Ok(())
    }

    fn set_exposure(&mut self, seconds: f64) -> Result<f64, DeviceError> {
        if !(seconds.is_finite() && seconds > 0.0 && seconds <= MAX_EXPOSURE_S) {
            return Err(SynthError::Exposure(seconds).into());
        }
        self.exposure_s = seconds;
        Ok(seconds)
    }

    fn capture(&mut self, consume: &mut dyn FnMut(&Frame<'_>)) -> Result<(), DeviceError> {
        let (k, j) = self.position.ok_or(SynthError::NoPosition)?;
        let mut start = self.clock.now();
        if let Some(rest) = self.settled_at.filter(|&t| t > start) {
            self.clock.sleep(rest - start);
            start = rest;
        }
        let deg = self.track.position_at(start).ok_or(SynthError::NoArm)?;
        let t = self.exposure_s;
        let seed = frame_seed(self.scene.seed, k, j);
        self.render_at(deg);
        let radiance = &self.lit.as_ref().expect("rendered above").1;
        let img = expose(&self.scene, &self.response, radiance, t, seed);
        self.clock.sleep(Duration::from_secs_f64(t));
        self.position = Some((k, j + 1));
        self.sequence += 1;
        let view = img.view()?;
        consume(&Frame {
            data: FrameData::Ldr(view),
            sequence: self.sequence,
            timestamp_us: start.as_micros() as u64,
            exposure_s: t,
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;
    use crate::device::{Arm, VirtualArm, VirtualArmConfig};
    use crate::synth::{render, Preset};

    fn small(p: Preset) -> Scene {
        Scene::preset(p).with_size(96, 72)
    }

    /// Captures one frame's samples.
    fn grab(cam: &mut dyn Camera) -> Vec<u16> {
        let mut got = Vec::new();
        cam.capture(&mut |f| {
            let FrameData::Ldr(v) = f.data else {
                panic!("an LDR frame");
            };
            got = v.samples().to_vec();
        })
        .unwrap();
        got
    }

    #[test]
    fn at_the_scenes_positions_it_delivers_synths_frames_byte_for_byte() {
        let scene = small(Preset::Marble);
        let want = render(&scene, scene.seed);
        let clock = ManualClock::new();
        let track = LightTrack::new();
        let mut arm = VirtualArm::new(VirtualArmConfig::default(), clock.clone(), track.clone());
        let mut cam = SynthCamera::new(scene.clone(), track, clock.clone()).unwrap();
        arm.home().unwrap();
        for (k, deg) in scene.commanded_deg().into_iter().enumerate() {
            arm.move_to(deg).unwrap();
            let rest = clock.elapsed() + Duration::from_millis(150);
            cam.begin_position(k, deg, Some(rest)).unwrap();
            for (j, (t, frame)) in want.frames[k].iter().enumerate() {
                assert_eq!(cam.set_exposure(*t).unwrap(), *t);
                assert!(grab(&mut cam) == frame.data, "position {k}, exposure {j}");
            }
        }
    }

    #[test]
    fn it_renders_where_the_arm_is_and_waits_for_rest() {
        let scene = small(Preset::Stripes);
        let clock = ManualClock::new();
        let track = LightTrack::new();
        let mut arm = VirtualArm::new(VirtualArmConfig::default(), clock.clone(), track.clone());
        let mut cam = SynthCamera::new(scene.clone(), track, clock.clone()).unwrap();
        // Before any position: refused, naming why.
        let e = cam.capture(&mut |_| {}).unwrap_err();
        assert!(
            e.to_string().contains("before the first light position"),
            "{e}"
        );
        arm.home().unwrap();
        arm.move_to(-20.0).unwrap();
        let end = clock.elapsed();
        cam.set_exposure(0.025).unwrap();
        // Told the arm comes to rest only after the ring-down: the camera waits for it.
        cam.begin_position(0, -20.0, Some(end + Duration::from_millis(150)))
            .unwrap();
        let settled = grab(&mut cam);
        assert!(clock.elapsed() >= end + Duration::from_millis(150));
        // Told it is at rest at once: the light is still swinging, the frame differs.
        arm.move_to(0.0).unwrap();
        arm.move_to(-20.0).unwrap();
        let end = clock.elapsed();
        clock.advance(Duration::from_millis(40));
        cam.begin_position(1, -20.0, Some(end)).unwrap();
        let swinging = grab(&mut cam);
        assert_ne!(settled, swinging);
        // Another arm angle lights the scene elsewhere: a different frame.
        arm.move_to(40.0).unwrap();
        clock.advance(Duration::from_millis(150));
        cam.begin_position(0, 40.0, None).unwrap();
        assert_ne!(grab(&mut cam), settled);
        // Exposures outside (0, 60] s are refused.
        assert!(cam.set_exposure(0.0).is_err());
        assert!(cam.set_exposure(f64::NAN).is_err());
        assert!(cam.set_exposure(61.0).is_err());
    }

    #[test]
    fn without_an_arm_there_is_no_light_to_render() {
        let mut cam = SynthCamera::new(
            small(Preset::Stripes),
            LightTrack::new(),
            ManualClock::new(),
        )
        .unwrap();
        cam.begin_position(0, 0.0, None).unwrap();
        let e = cam.capture(&mut |_| {}).unwrap_err();
        assert!(e.to_string().contains("--arm virtual"), "{e}");
    }
}

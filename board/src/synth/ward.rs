//! The synthetic truth's own isotropic Ward BRDF, written from the formula and sharing no
//! code with the core's `spherefit::ward` (which the fit uses): every recording
//! `spherefit synth` renders is shaded with this one, so a wrong lobe shape, a wrong
//! `1/√(cos θi cos θr)` or a wrong normalisation in the core cannot be matched by the truth
//! it is scored against.
//!
//! The model is the paper's eq. (2), Ward's isotropic lobe with the normalisation of Ward
//! (1992):
//!
//! `f(n, l, v) = ρd/π + ρs · exp(−tan²δ / α²) / (4π α² √(cos θi cos θr))`,
//!
//! with `cos θi = n·l`, `cos θr = n·v`, δ the angle between n and the half vector and α
//! the RMS slope (the core and the files call it β). It is evaluated here from the
//! *unnormalised* half vector `h = l + v`, split into its parts along and across n:
//! `tan δ = |h − (h·n) n| / (h·n)`. (The core takes `cos δ = n·ĥ` and forms
//! `(1 − cos²δ)/cos²δ`; the two agree to rounding, `tests/synth.rs` checks it at 10⁴
//! random configurations, and `tests/data/ward/` pins values computed by NumPy.)
//!
//! Units: the BRDF is in 1/sr; what a camera sees of a surface lit with irradiance `E`
//! (`I/r²` for a point light) is `E · f · cos θi`. Vectors are unit vectors pointing away
//! from the surface (`l` to the light, `v` to the viewer).

/// One isotropic Ward material, as the renderer shades it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WardBrdf {
    /// Diffuse albedo per channel.
    pub rho_d: [f64; 3],
    /// Specular albedo per channel.
    pub rho_s: [f64; 3],
    /// RMS slope α (β in the files and the core).
    pub alpha: f64,
}

impl WardBrdf {
    /// The BRDF per channel (1/sr) at unit `n`, `l`, `v`, and cos θi; `None` where the
    /// surface is not lit or not seen (n·l ≤ 0 or n·v ≤ 0).
    pub fn eval(&self, n: [f64; 3], l: [f64; 3], v: [f64; 3]) -> Option<([f64; 3], f64)> {
        let cos_i = n[0] * l[0] + n[1] * l[1] + n[2] * l[2];
        let cos_r = n[0] * v[0] + n[1] * v[1] + n[2] * v[2];
        if !(cos_i > 0.0 && cos_r > 0.0) {
            return None;
        }
        // h·n = cos θi + cos θr > 0 here, so δ < 90°.
        let h = [l[0] + v[0], l[1] + v[1], l[2] + v[2]];
        let along = cos_i + cos_r;
        let across = [
            h[0] - along * n[0],
            h[1] - along * n[1],
            h[2] - along * n[2],
        ];
        let tan2 = (across[0] * across[0] + across[1] * across[1] + across[2] * across[2])
            / (along * along);
        let a2 = self.alpha * self.alpha;
        let lobe =
            libm::exp(-tan2 / a2) / (4.0 * core::f64::consts::PI * a2 * libm::sqrt(cos_i * cos_r));
        let f =
            core::array::from_fn(|c| self.rho_d[c] / core::f64::consts::PI + self.rho_s[c] * lobe);
        Some((f, cos_i))
    }

    /// What the camera sees under `irradiance` (per channel): `E · f · cos θi`, 0 where
    /// the surface is not lit or not seen.
    pub fn radiance(
        &self,
        n: [f64; 3],
        l: [f64; 3],
        v: [f64; 3],
        irradiance: [f64; 3],
    ) -> [f64; 3] {
        match self.eval(n, l, v) {
            Some((f, cos_i)) => core::array::from_fn(|c| irradiance[c] * f[c] * cos_i),
            None => [0.0; 3],
        }
    }
}

"""spherefit's recovered material for Mitsuba 3: the isotropic Ward BRDFs themselves, mixed
per texel by the weight textures, as a Python BSDF plugin (no conversion). Written by
`spherefit export --format mitsuba` beside `scene-ward.xml` (docs/export.md).

Use (any variant; tested with scalar_rgb):

    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    import ward                       # this file: registers the BSDF "spherefit_ward"
    scene = mi.load_file("scene-ward.xml")
    image = mi.render(scene)

The BSDF (spherefit::ward, the fit's own model) for K materials m = 0..K-1:

    f · cos θi = Σ_m γ_m(uv) · (ρd_m/π + ρs_m · exp(−tan²δ/β_m²) / (4π β_m² √(cos θi cos θo))) · cos θi

with θi the light's angle, θo the viewer's, δ the half vector's angle from the normal, and
γ_m the texture `weight_m` (bilinear, as spherefit's renderer reads its texture).
Properties: `rho_d_m`, `rho_s_m` (rgb), `beta_m` (float) and `weight_m` (texture) for
m = 0, 1, ...; a single material without `weight_0` has weight 1. Both sides shade alike
(the side the viewer is on), as spherefit's tracer does. Sampling is cosine-weighted on the
viewer's side (correct for any integrator, tuned for none).
"""

import drjit as dr
import mitsuba as mi


class SpherefitWard(mi.BSDF):
    """Σ_m γ_m · Ward_m (module docs)."""

    def __init__(self, props):
        mi.BSDF.__init__(self, props)
        self.materials = []
        m = 0
        while f"beta_{m}" in props:
            rho_d = props[f"rho_d_{m}"]
            rho_s = props[f"rho_s_{m}"]
            beta = float(props[f"beta_{m}"])
            if not beta > 0.0:
                raise ValueError(f"spherefit_ward: beta_{m} must be positive, not {beta}")
            weight = props[f"weight_{m}"] if f"weight_{m}" in props else None
            self.materials.append(
                (mi.Color3f(rho_d[0], rho_d[1], rho_d[2]),
                 mi.Color3f(rho_s[0], rho_s[1], rho_s[2]), beta, weight)
            )
            m += 1
        if not self.materials:
            raise ValueError("spherefit_ward: no material (rho_d_0, rho_s_0, beta_0)")
        if len(self.materials) > 1 and any(w is None for *_, w in self.materials):
            raise ValueError("spherefit_ward: with several materials each needs weight_m")
        flags = (mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.DiffuseReflection
                 | mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
                 | mi.BSDFFlags.SpatiallyVarying)
        self.m_flags = flags
        self.m_components = [flags]

    def eval(self, ctx, si, wo, active=True):
        cos_o = mi.Frame3f.cos_theta(si.wi)
        # The viewer's side is the front (spherefit shades the side it sees).
        side = dr.select(cos_o < 0.0, -1.0, 1.0)
        cos_o = cos_o * side
        cos_i = mi.Frame3f.cos_theta(wo) * side
        h = dr.normalize(si.wi + wo)
        c2 = dr.clip(h.z * h.z, 1e-24, 1.0)
        tan2 = dr.maximum((1.0 - c2) / c2, 0.0)
        root = dr.sqrt(dr.maximum(cos_i * cos_o, 1e-30))
        value = mi.Color3f(0.0)
        for rho_d, rho_s, beta, weight in self.materials:
            b2 = beta * beta
            lobe = dr.exp(-tan2 / b2) / (4.0 * dr.pi * b2 * root)
            g = 1.0 if weight is None else weight.eval_1(si, active)
            value += g * (rho_d * dr.inv_pi + rho_s * lobe)
        ok = active & (cos_i > 0.0) & (cos_o > 0.0)
        return dr.select(ok, value * cos_i, mi.Color3f(0.0))

    def pdf(self, ctx, si, wo, active=True):
        side = dr.select(mi.Frame3f.cos_theta(si.wi) < 0.0, -1.0, 1.0)
        cos_i = mi.Frame3f.cos_theta(wo) * side
        return dr.select(active & (cos_i > 0.0), cos_i * dr.inv_pi, 0.0)

    def eval_pdf(self, ctx, si, wo, active=True):
        return self.eval(ctx, si, wo, active), self.pdf(ctx, si, wo, active)

    def sample(self, ctx, si, sample1, sample2, active=True):
        side = dr.select(mi.Frame3f.cos_theta(si.wi) < 0.0, -1.0, 1.0)
        local = mi.warp.square_to_cosine_hemisphere(sample2)
        wo = mi.Vector3f(local.x, local.y, local.z * side)
        bs = mi.BSDFSample3f()
        bs.wo = wo
        bs.pdf = self.pdf(ctx, si, wo, active)
        bs.eta = 1.0
        bs.sampled_type = mi.UInt32(+mi.BSDFFlags.GlossyReflection)
        bs.sampled_component = 0
        value = self.eval(ctx, si, wo, active)
        return bs, dr.select(bs.pdf > 0.0, value / bs.pdf, mi.Color3f(0.0))

    def to_string(self):
        return f"SpherefitWard[{len(self.materials)} materials]"


mi.register_bsdf("spherefit_ward", lambda props: SpherefitWard(props))

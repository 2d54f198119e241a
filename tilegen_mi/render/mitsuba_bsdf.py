"""The ``lambert_ggx`` Mitsuba 3 BSDF: exactly the built-in flash model of :mod:`tilegen_mi.render.builtin`.

``f = (1 - metallic) * albedo / pi + D G F / (4 cos_i cos_o)`` with GGX ``D`` (alpha = max(roughness^2,
min_alpha)), separable Smith-GGX ``G`` (or Smith-Schlick, k = alpha/2, with ``geometry="schlick"``) and
Schlick ``F`` with ``F0 = lerp(0.04, albedo, metallic)``. All three inputs are textures (spatially varying,
differentiable). Importance sampling mixes GGX visible-normal sampling and cosine-hemisphere sampling, so
area lights and environment maps converge too (the flash scene only needs ``eval``).

XML usage (textures are usually nested in a ``normalmap`` BSDF)::

    <bsdf type="lambert_ggx">
        <texture type="bitmap" name="albedo">    <string name="filename" value="albedo.exr"/> ... </texture>
        <texture type="bitmap" name="roughness"> ... </texture>
        <texture type="bitmap" name="metallic">  ... </texture>
        <float name="min_alpha" value="0.001"/>      <!-- optional -->
        <string name="geometry" value="smith_ggx"/>  <!-- optional: smith_ggx | schlick -->
    </bsdf>

:func:`register` must run after every ``mi.set_variant``; :mod:`tilegen_mi.render.mitsuba` hooks it into
``tilegen_mi.system.backend.mitsuba`` (:func:`tilegen_mi.system.backend.on_variant_set`).
"""
from __future__ import annotations

PLUGIN_NAME = "lambert_ggx"
_REGISTERED: set[str] = set()


def _make_class(mi, dr):
    """Build the BSDF class for the currently active variant."""

    class LambertGGX(mi.BSDF):
        """Lambert diffuse + Cook-Torrance GGX, textured albedo / roughness / metallic."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            self.albedo = props.get_texture("albedo", 0.5)
            self.roughness = props.get_texture("roughness", 0.5)
            self.metallic = props.get_texture("metallic", 0.0)
            self.min_alpha = float(props.get("min_alpha", 1e-3))
            self.geometry = str(props.get("geometry", "smith_ggx"))
            if self.geometry not in ("smith_ggx", "schlick"):
                raise ValueError(f"lambert_ggx: geometry must be 'smith_ggx' or 'schlick', got {self.geometry!r}")
            flags = (mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.GlossyReflection
                     | mi.BSDFFlags.FrontSide | mi.BSDFFlags.SpatiallyVarying)
            self.m_components = [flags]
            self.m_flags = flags

        # -- model ---------------------------------------------------------------------------------
        def _lookup(self, si, active):
            albedo = self.albedo.eval(si, active)
            rough = self.roughness.eval_1(si, active)
            metal = self.metallic.eval_1(si, active)
            alpha = dr.maximum(rough * rough, self.min_alpha)
            return albedo, alpha, metal

        def _g1(self, c, alpha):
            if self.geometry == "schlick":
                k = alpha * 0.5
                return c / (c * (1.0 - k) + k)
            a2 = alpha * alpha
            return 2.0 * c / (c + dr.sqrt(a2 + (1.0 - a2) * c * c))

        def _value(self, si, wo, albedo, alpha, metal, active):
            """f * cos_o for local directions (cos_i, cos_o > 0 is folded into ``active``)."""
            cos_i = mi.Frame3f.cos_theta(si.wi)
            cos_o = mi.Frame3f.cos_theta(wo)
            active = active & (cos_i > 0) & (cos_o > 0)
            ci = dr.maximum(cos_i, 1e-6)
            co = dr.maximum(cos_o, 1e-6)
            h = dr.normalize(si.wi + wo)
            n_h = dr.clip(mi.Frame3f.cos_theta(h), 0.0, 1.0)
            v_h = dr.clip(dr.dot(si.wi, h), 0.0, 1.0)
            a2 = alpha * alpha
            D = a2 / (dr.pi * dr.square(n_h * n_h * (a2 - 1.0) + 1.0))
            G = self._g1(ci, alpha) * self._g1(co, alpha)
            f0 = dr.lerp(mi.Color3f(0.04), albedo, metal)
            Fr = f0 + (1.0 - f0) * dr.power(1.0 - v_h, 5)
            spec = D * G * Fr / (4.0 * ci * co)
            diff = (1.0 - metal) * albedo * dr.inv_pi
            return dr.select(active, (diff + spec) * co, 0.0), active

        @staticmethod
        def _spec_prob(albedo, metal):
            """Probability of sampling the GGX lobe, from the lobes' rough weights, in [0.1, 0.9]."""
            spec_w = dr.lerp(0.04, mi.luminance(albedo), metal)
            diff_w = (1.0 - metal) * mi.luminance(albedo)
            return dr.clip(spec_w / dr.maximum(spec_w + diff_w, 1e-6), 0.1, 0.9)

        def _pdf(self, si, wo, albedo, alpha, metal, active):
            cos_i = mi.Frame3f.cos_theta(si.wi)
            cos_o = mi.Frame3f.cos_theta(wo)
            active = active & (cos_i > 0) & (cos_o > 0)
            p_spec = self._spec_prob(albedo, metal)
            distr = mi.MicrofacetDistribution(mi.MicrofacetType.GGX, alpha, True)
            m = dr.normalize(si.wi + wo)
            pdf_spec = distr.pdf(si.wi, m) / (4.0 * dr.abs(dr.dot(wo, m)))
            pdf_diff = mi.warp.square_to_cosine_hemisphere_pdf(wo)
            pdf = p_spec * pdf_spec + (1.0 - p_spec) * pdf_diff
            return dr.select(active, pdf, 0.0)

        # -- mi.BSDF interface -----------------------------------------------------------------------
        def eval(self, ctx, si, wo, active=True):
            albedo, alpha, metal = self._lookup(si, active)
            value, _ = self._value(si, wo, albedo, alpha, metal, active)
            return value

        def pdf(self, ctx, si, wo, active=True):
            albedo, alpha, metal = self._lookup(si, active)
            return self._pdf(si, wo, albedo, alpha, metal, active)

        def eval_pdf(self, ctx, si, wo, active=True):
            albedo, alpha, metal = self._lookup(si, active)
            value, _ = self._value(si, wo, albedo, alpha, metal, active)
            return value, self._pdf(si, wo, albedo, alpha, metal, active)

        def sample(self, ctx, si, sample1, sample2, active=True):
            cos_i = mi.Frame3f.cos_theta(si.wi)
            active = active & (cos_i > 0)
            albedo, alpha, metal = self._lookup(si, active)
            p_spec = self._spec_prob(albedo, metal)
            choose_spec = sample1 < p_spec
            distr = mi.MicrofacetDistribution(mi.MicrofacetType.GGX, alpha, True)
            m, _ = distr.sample(si.wi, sample2)
            wo_spec = mi.reflect(si.wi, m)
            wo_diff = mi.warp.square_to_cosine_hemisphere(sample2)
            wo = dr.select(choose_spec, wo_spec, wo_diff)
            value, ok = self._value(si, wo, albedo, alpha, metal, active)
            pdf = self._pdf(si, wo, albedo, alpha, metal, active)
            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = wo
            bs.pdf = pdf
            bs.eta = 1.0
            bs.sampled_type = dr.select(choose_spec, mi.UInt32(int(mi.BSDFFlags.GlossyReflection)),
                                        mi.UInt32(int(mi.BSDFFlags.DiffuseReflection)))
            bs.sampled_component = mi.UInt32(0)
            ok = ok & (pdf > 0)
            return bs, dr.select(ok, value / dr.maximum(pdf, 1e-12), 0.0)

        def eval_diffuse_reflectance(self, si, active=True):
            albedo, _, metal = self._lookup(si, active)
            return (1.0 - metal) * albedo

        def traverse(self, callback):
            callback.put("albedo", self.albedo, mi.ParamFlags.Differentiable)
            callback.put("roughness", self.roughness, mi.ParamFlags.Differentiable)
            callback.put("metallic", self.metallic, mi.ParamFlags.Differentiable)

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            return (f"LambertGGX[\n  albedo={self.albedo},\n  roughness={self.roughness},\n"
                    f"  metallic={self.metallic},\n  min_alpha={self.min_alpha}, geometry={self.geometry}\n]")

    return LambertGGX


def register(mi) -> None:
    """Register ``lambert_ggx`` for the active variant of ``mi`` (idempotent; call after ``set_variant``)."""
    variant = mi.variant()
    if variant is None or variant in _REGISTERED:
        return
    import drjit as dr

    cls = _make_class(mi, dr)
    mi.register_bsdf(PLUGIN_NAME, lambda props: cls(props))
    _REGISTERED.add(variant)


__all__ = ["register", "PLUGIN_NAME"]

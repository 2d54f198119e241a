"""Differentiable Mitsuba 3 rendering of :class:`~tilegen_mi.maps.material.Material` batches from torch.

A scene XML is loaded ONCE; its bitmap textures (placeholders on disk) are replaced at every call by the
material's maps, and ``mi.render`` runs inside ``dr.wrap(source='torch', target='drjit')`` so gradients flow
back to every torch map, to ``height_scale`` (the normal map is derived in torch) and to ``light_scale``.

Which texture gets which map is decided by the texture's parameter name (the last component of its
``mi.traverse`` key before ``.data``), see :data:`TEXTURE_ROLES` and ``docs/scenes.md``. Texture data are
passed in Mitsuba's bitmap layout: (H, W, C) float32, row 0 = top of the image (the scenes' ``to_uv``
transform flips v, so row 0 appears at the top of the rendered plane). Scene files, placeholders and the
sky are :mod:`tilegen_mi.render.scenes`.
"""
from __future__ import annotations

import copy

import torch

from ..system.backend import mitsuba, on_variant_set
from ..errors import InputError, SceneError
from ..maps.material import Material
from .mitsuba_bsdf import register as register_bsdf
from .scenes import check_scene, load_scene, resolve_scene, scene_defaults, scene_text, sky_envmap_path

on_variant_set(register_bsdf)  # lambert_ggx exists in every variant the package sets

# parameter name in the scene -> (map role, channels)
TEXTURE_ROLES: dict[str, tuple[str, int]] = {
    "albedo": ("albedo", 3),
    "base_color": ("albedo", 3),
    "reflectance": ("albedo", 3),
    "diffuse_reflectance": ("albedo", 3),
    "specular_reflectance": ("albedo", 3),
    "roughness": ("roughness", 1),
    "alpha": ("alpha", 1),
    "alpha_u": ("alpha", 1),
    "alpha_v": ("alpha", 1),
    "metallic": ("metallic", 1),
    "normalmap": ("normal", 3),
    "height": ("height", 1),
}
"""Texture parameter names the renderer fills, with the map they receive:
albedo/base_color/reflectance/diffuse_reflectance/specular_reflectance <- linear albedo (RGB);
roughness <- roughness; alpha/alpha_u/alpha_v <- max(roughness^2, 1e-3); metallic <- metallic (0 when absent);
normalmap <- (n + 1)/2 of the OpenGL tangent-space normal; height <- height in [0, 1]."""

INTEGRATORS = ("direct", "prb", "path", "direct_projective", "prb_projective")
MIN_ALPHA = 1e-3


# ------------------------------------------------------------------------------------------------
# validation and layout
# ------------------------------------------------------------------------------------------------
def check_texture(name: str, t: torch.Tensor, channels: int | None = None) -> torch.Tensor:
    """Validate a texture tensor before it reaches Dr.Jit (wrong shapes can kill the process there).

    Args:
        name: texture key, for error messages.
        t: (H, W, C) tensor, C in {1, 3}.
        channels: required C (the scene texture's channel count), or None.

    Returns:
        ``t`` as contiguous float32 on the CPU (differentiable view/copy).

    Raises:
        TypeError / ValueError naming the texture and the expected layout.
    """
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"texture {name!r}: expected a torch.Tensor, got {type(t).__name__}")
    if t.ndim != 3 or t.shape[-1] not in (1, 3):
        raise ValueError(f"texture {name!r}: expected shape (H, W, C) with C in (1, 3), got {tuple(t.shape)}"
                         " (channels-first (C, H, W) or RGBA textures are not accepted)")
    if channels is not None and t.shape[-1] != channels:
        raise ValueError(f"texture {name!r}: the scene texture has {channels} channel(s), got {t.shape[-1]}; "
                         "use a 1-channel EXR placeholder for scalar maps and RGB for colour maps")
    if t.shape[0] < 1 or t.shape[1] < 1:
        raise ValueError(f"texture {name!r}: empty texture {tuple(t.shape)}")
    if not t.is_floating_point():
        raise TypeError(f"texture {name!r}: expected a float tensor, got {t.dtype}")
    t = t.to(device="cpu", dtype=torch.float32).contiguous()
    if not bool(torch.isfinite(t.detach()).all()):
        raise ValueError(f"texture {name!r}: contains NaN or Inf")
    return t


def to_hwc(t: torch.Tensor) -> torch.Tensor:
    """(C, H, W) -> contiguous (H, W, C) float32 (Mitsuba bitmap layout; row 0 = image top)."""
    return t.permute(1, 2, 0).to(torch.float32).contiguous()


def _seed_pair(seed: int, index: int) -> tuple[int, int]:
    """Two different 31-bit seeds (primal, gradient pass) derived from (seed, batch index)."""
    x = (int(seed) * 0x9E3779B1 + int(index) * 0x85EBCA77 + 0x165667B1) & 0xFFFFFFFF
    x ^= x >> 16
    x = (x * 0x7FEB352D) & 0xFFFFFFFF
    x ^= x >> 15
    x = (x * 0x846CA68B) & 0xFFFFFFFF
    x ^= x >> 16
    primal = x & 0x7FFFFFFF
    return primal, primal ^ 0x5BD1E995


def _mi(variant: str | None = None):
    return mitsuba(variant)


# ------------------------------------------------------------------------------------------------
# the renderer
# ------------------------------------------------------------------------------------------------
class MitsubaRenderer:
    """Differentiable Mitsuba 3 renderer with the same call signature as the built-in renderer.

    Args:
        scene: ``None``/``"flash"`` (scenes/flash.xml), ``"preview"`` (tiled) or a path to a scene XML that
            follows the texture naming of ``docs/scenes.md``.
        res: film resolution (square). ``None`` renders at the material's resolution (the film is resized
            on the fly; each new size compiles its kernels once).
        spp: samples per pixel (keep it a fixed power of two: other values recompile kernels).
        integrator: ``"direct"`` (default; BSDF samples are skipped when every emitter is a delta light),
            ``"prb"``, ``"path"``, ``"direct_projective"``, ``"prb_projective"``, a dict for
            ``mi.load_dict`` or an ``mi.Integrator``. ``prb_basic`` is refused (black with point lights).
        seed: base seed; call ``i`` without an explicit seed uses ``seed + i`` (fresh noise, no recompile).
        max_depth: path length for path-type integrators (2 = direct lighting, what the flash model has).
        variant: Mitsuba variant (default: :func:`tilegen_mi.system.backend.default_variant`).
        **scene_params: values for the scene's ``<default>`` parameters, e.g. ``bsdf="principled"``,
            ``light="area"``, ``tile=2``, ``wrap="repeat"``, ``filter="nearest"``.

    Call:
        ``renderer(material, seed=None, light_scale=1.0) -> (B, 3, H, W)`` linear radiance (torch, on the
        material's device), differentiable w.r.t. every map, ``height_scale`` and ``light_scale``
        (scalar or (B,) tensor).
    """

    def __init__(self, scene=None, res: int | None = 256, spp: int = 4, integrator="direct", seed: int = 0,
                 max_depth: int = 2, variant: str | None = None, **scene_params):
        self.mi = _mi(variant)
        import drjit as dr

        self.dr = dr
        self.scene_path = resolve_scene(scene)
        self.res = None if res is None else int(res)
        if self.res is not None and self.res < 1:
            raise InputError(f"res must be positive, got {res}")
        self.spp = int(spp)
        if self.spp < 1:
            raise InputError(f"spp must be >= 1, got {spp}")
        self.seed = int(seed)
        self.max_depth = int(max_depth)
        self._calls = 0
        self.scene_params = self._scene_arguments(scene_params, integrator)
        self.scene = load_scene(self.scene_path, self.scene_params, self.mi)
        self.integrator = self._make_integrator(integrator)
        self.params = self.mi.traverse(self.scene)
        self.texture_keys: dict[str, tuple[str, int]] = {}
        film_keys = []
        for k in list(self.params.keys()):
            parts = k.split(".")
            if len(parts) >= 2 and parts[-1] == "data" and parts[-2] in TEXTURE_ROLES:
                value = self.params[k]
                shape = tuple(getattr(value, "shape", ()))
                if len(shape) != 3:
                    continue
                role, _ = TEXTURE_ROLES[parts[-2]]
                self.texture_keys[k] = (role, int(shape[-1]))
            elif k.endswith("film.size"):
                film_keys.append(k)
        if not self.texture_keys:
            raise SceneError(
                f"scene {self.scene_path} has no bitmap textures named {sorted(TEXTURE_ROLES)}; "
                "see docs/scenes.md for the names a scene must use")
        self.film_key = film_keys[0] if film_keys else None
        self.params.keep(list(self.texture_keys) + ([self.film_key] if self.film_key else []))
        self._film_size = tuple(int(v) for v in self.params[self.film_key]) if self.film_key else None
        if self.res is not None and self._film_size != (self.res, self.res):
            self._set_film((self.res, self.res))
        self._wrapped = self._make_wrapped()

    # -- set-up ----------------------------------------------------------------------------------------
    def _scene_arguments(self, given: dict, integrator) -> dict:
        declared = scene_defaults(self.scene_path)
        unknown = [k for k in given if k not in declared]
        if unknown:
            raise SceneError(f"scene {self.scene_path.name} declares no parameter(s) {unknown}; "
                             f"declared: {sorted(declared)}; see docs/scenes.md")
        args = {k: str(v) for k, v in given.items()}
        auto = {}
        if "res" in declared and self.res is not None:
            auto["res"] = str(self.res)
        if "spp" in declared:
            auto["spp"] = str(self.spp)
        if "integrator" in declared and isinstance(integrator, str) and integrator in INTEGRATORS:
            auto["integrator"] = integrator
        check_scene(self.scene_path, args)  # includes, files and $parameters, through the scene search path
        merged = {**declared, **auto, **args}
        text = scene_text(self.scene_path, merged)
        if "envmap" in declared and "envmap" not in args and "$envmap" in text:
            auto["envmap"] = str(sky_envmap_path())
        for k in list(auto):
            if k in args or f"${k}" not in text:
                auto.pop(k)
        return {**auto, **args}

    def _make_integrator(self, integrator):
        mi = self.mi
        if isinstance(integrator, mi.Integrator):
            return integrator
        if isinstance(integrator, dict):
            return mi.load_dict(integrator)
        if integrator == "prb_basic":
            raise InputError("integrator 'prb_basic' renders black with point lights and gives zero gradients; "
                             "use 'direct' or 'prb'")
        if integrator not in INTEGRATORS:
            raise InputError(f"unknown integrator {integrator!r}; expected one of {INTEGRATORS}, a dict or an "
                             "mi.Integrator")
        if integrator == "direct":
            all_delta = all(mi.has_flag(e.flags(), mi.EmitterFlags.Delta) for e in self.scene.emitters())
            return mi.load_dict({"type": "direct", "emitter_samples": 1, "bsdf_samples": 0 if all_delta else 1})
        if integrator == "direct_projective":
            return mi.load_dict({"type": "direct_projective"})
        return mi.load_dict({"type": integrator, "max_depth": self.max_depth})

    def _set_film(self, size_wh: tuple[int, int]) -> None:
        if self.film_key is None:
            raise SceneError(f"scene {self.scene_path} has no film size parameter; cannot change the resolution")
        self.params[self.film_key] = self.mi.ScalarVector2u(int(size_wh[0]), int(size_wh[1]))
        self.params.update()
        self._film_size = tuple(int(v) for v in size_wh)

    def _make_wrapped(self):
        mi, dr = self.mi, self.dr
        keys = list(self.texture_keys)
        params, scene = self.params, self.scene
        integrator = self.integrator

        @dr.wrap(source="torch", target="drjit")
        def render_op(textures, light_scale, spp, seed, seed_grad):
            for k, t in zip(keys, textures):
                params[k] = t
            params.update()
            img = mi.render(scene, params, integrator=integrator, spp=spp, seed=seed, seed_grad=seed_grad)
            return img * light_scale

        return render_op

    # -- per call ----------------------------------------------------------------------------------------
    def textures_for(self, material: Material, index: int = 0, normal: torch.Tensor | None = None) -> list:
        """The validated (H, W, C) tensors for batch item ``index``, in :attr:`texture_keys` order."""
        cache: dict[str, torch.Tensor] = {}

        def get(role: str) -> torch.Tensor:
            if role not in cache:
                b = slice(index, index + 1)
                if role == "albedo":
                    x = material.albedo[b]
                elif role == "roughness":
                    x = material.roughness[b]
                elif role == "alpha":
                    x = (material.roughness[b] ** 2).clamp_min(MIN_ALPHA)
                elif role == "metallic":
                    x = material.metallic_or_zero()[b]
                elif role == "height":
                    x = material.height[b]
                elif role == "normal":
                    n = material.normal() if normal is None else normal
                    x = n[b] * 0.5 + 0.5
                else:  # pragma: no cover - TEXTURE_ROLES is closed
                    raise KeyError(role)
                cache[role] = to_hwc(x[0])
            return cache[role]

        return [check_texture(k, get(role), ch) for k, (role, ch) in self.texture_keys.items()]

    def __call__(self, material: Material, seed: int | None = None,
                 light_scale: float | torch.Tensor = 1.0) -> torch.Tensor:
        if not isinstance(material, Material):
            raise TypeError(f"MitsubaRenderer expects a Material, got {type(material).__name__}")
        B = material.batch
        H, W = material.size
        if self.res is None and self._film_size != (W, H):
            self._set_film((W, H))
        if seed is None:
            seed = self.seed + self._calls
        self._calls += 1
        ls = torch.as_tensor(light_scale, dtype=torch.float32)
        if ls.ndim > 1 or (ls.ndim == 1 and ls.shape[0] not in (1, B)):
            raise ValueError(f"light_scale must be a scalar or a (B={B},) tensor, got shape {tuple(ls.shape)}")
        ls = ls.reshape(-1).to("cpu")
        normal = material.normal() if any(r == "normal" for r, _ in self.texture_keys.values()) else None
        out = []
        for b in range(B):
            tex = self.textures_for(material, b, normal)
            s_primal, s_grad = _seed_pair(seed, b)
            lsb = ls[b if ls.shape[0] > 1 else 0].reshape(1)
            img = self._wrapped(tex, lsb, self.spp, s_primal, s_grad)
            out.append(img[..., :3].permute(2, 0, 1))
        return torch.stack(out, 0).to(material.device)

    def with_spp(self, spp: int) -> "MitsubaRenderer":
        """The same renderer (the loaded scene shared, nothing reloaded) at ``spp`` samples per pixel."""
        if int(spp) < 1:
            raise InputError(f"spp must be positive, got {spp}")
        other = copy.copy(self)
        other.spp = int(spp)
        return other

    def __repr__(self) -> str:
        return (f"MitsubaRenderer(scene={str(self.scene_path)!r}, res={self.res}, spp={self.spp}, "
                f"params={self.scene_params}, textures={ {k: r for k, (r, _) in self.texture_keys.items()} })")


# ------------------------------------------------------------------------------------------------
# conveniences
# ------------------------------------------------------------------------------------------------
_TILED_CACHE: dict[tuple, MitsubaRenderer] = {}


def render_tiled(material: Material, n: int = 2, res: int = 512, spp: int = 16, seed: int = 0,
                 light_scale: float | torch.Tensor = 1.0, integrator: str = "direct", **scene_params) -> torch.Tensor:
    """Render an ``n x n`` tiled preview (scenes/preview.xml, repeat wrap) with Mitsuba.

    Renderers are cached per configuration, so repeated calls do not reload the scene.

    Returns:
        (B, 3, res, res) linear radiance.
    """
    n = int(n)
    if n < 1:
        raise InputError(f"n must be >= 1, got {n}")
    key = (n, int(res), int(spp), integrator, tuple(sorted((k, str(v)) for k, v in scene_params.items())))
    r = _TILED_CACHE.get(key)
    if r is None:
        params = {"tile": n, "wrap": "repeat", **scene_params}
        r = MitsubaRenderer("preview", res=res, spp=spp, integrator=integrator, **params)
        _TILED_CACHE[key] = r
    return r(material, seed=seed, light_scale=light_scale)


__all__ = ["MitsubaRenderer", "render_tiled", "TEXTURE_ROLES", "INTEGRATORS", "check_texture", "to_hwc"]

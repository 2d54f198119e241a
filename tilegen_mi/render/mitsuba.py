"""Differentiable Mitsuba 3 rendering of :class:`~tilegen_mi.maps.material.Material` batches from torch.

A scene XML is loaded ONCE; its bitmap textures (placeholders on disk) are replaced at every call by the
material's maps, and ``mi.render`` runs inside ``dr.wrap(source='torch', target='drjit')`` so gradients flow
back to every torch map, to ``height_scale`` (the normal map is derived in torch) and to ``light_scale``.

Which texture gets which map is decided by the texture's parameter name (the last component of its
``mi.traverse`` key before ``.data``), see :data:`TEXTURE_ROLES` and ``docs/scenes.md``. Texture data are
passed in Mitsuba's bitmap layout: (H, W, C) float32, row 0 = top of the image (the scenes' ``to_uv``
transform flips v, so row 0 appears at the top of the rendered plane).
"""
from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import torch

from ..maps.material import Material
from ..util import atomic_path, scenes_dir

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

BUILTIN_SCENES = ("flash", "preview")
INTEGRATORS = ("direct", "prb", "path", "direct_projective", "prb_projective")
MIN_ALPHA = 1e-3
_AUTO_PARAMS = ("res", "spp", "integrator", "envmap")


# ------------------------------------------------------------------------------------------------
# files: scene lookup, placeholder textures, procedural sky
# ------------------------------------------------------------------------------------------------
def cache_dir() -> Path:
    """Writable cache folder for generated assets: ``$TILEGEN_CACHE`` or ``~/.cache/tilegen_mi``."""
    env = os.environ.get("TILEGEN_CACHE")
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "tilegen_mi"
    base.mkdir(parents=True, exist_ok=True)
    return base


def resolve_scene(scene: str | os.PathLike | None) -> Path:
    """``None``/``"flash"`` -> scenes/flash.xml, ``"preview"`` -> scenes/preview.xml, else a file path."""
    if scene is None:
        scene = "flash"
    s = str(scene)
    if s in BUILTIN_SCENES:
        path = scenes_dir() / f"{s}.xml"
    else:
        path = Path(s).expanduser()
    if not path.is_file():
        raise FileNotFoundError(f"scene file {path} not found; pass one of {BUILTIN_SCENES} or an XML path")
    return path.resolve()


def scene_defaults(path: str | os.PathLike) -> dict[str, str]:
    """The ``<default name=... value=...>`` parameters declared at the top of a scene file."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ValueError(f"scene file {path} is not valid XML: {e}") from e
    return {d.get("name"): d.get("value") for d in root.findall("default") if d.get("name")}


def _scene_text(path: Path, params: dict[str, str], depth: int = 0) -> str:
    """Text of a scene and (recursively) of the files it includes, with ``$name`` substituted."""
    text = path.read_text(errors="replace")
    if depth > 8:
        return text
    try:
        root = ET.fromstring(text)
    except ET.ParseError:
        return text
    for inc in root.iter("include"):
        fn = inc.get("filename") or ""
        for k, v in params.items():
            fn = fn.replace(f"${k}", str(v))
        p = (path.parent / fn)
        if p.is_file():
            text += "\n" + _scene_text(p, params, depth + 1)
    return text


def write_placeholder_textures(folder: str | os.PathLike) -> list[Path]:
    """Write the 4x4 float EXR placeholders the bundled scenes reference (neutral grey material).

    Files: albedo.exr (RGB 0.5), roughness.exr (0.5), alpha.exr (0.25), metallic.exr (0), normal.exr (flat,
    encoded (0.5, 0.5, 1)), height.exr (0.5). Returns the written paths.
    """
    mi = _mi()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {
        "albedo": np.full((4, 4, 3), 0.5, np.float32),
        "roughness": np.full((4, 4, 1), 0.5, np.float32),
        "alpha": np.full((4, 4, 1), 0.25, np.float32),
        "metallic": np.zeros((4, 4, 1), np.float32),
        "normal": np.tile(np.array([0.5, 0.5, 1.0], np.float32), (4, 4, 1)),
        "height": np.full((4, 4, 1), 0.5, np.float32),
    }
    out = []
    for name, a in arrays.items():
        path = folder / f"{name}.exr"
        with atomic_path(path) as tmp:
            mi.Bitmap(a).write(str(tmp))  # synchronous write (async EXR writes can hang later reads)
        out.append(path)
    return out


def procedural_sky(width: int = 256, height: int = 128, sun_elevation_deg: float = 50.0, sun_u: float = 0.3,
                   sun_sigma_deg: float = 3.0, sun_fraction: float = 0.5) -> np.ndarray:
    """A latitude-longitude HDR sky in Mitsuba's ``envmap`` convention (+y = zenith, row 0 = zenith).

    Blue-to-white gradient above the horizon, dark ground below, and a Gaussian sun carrying
    ``sun_fraction`` of the irradiance. Normalised so that the irradiance on a +y-facing plane is pi
    (a white Lambertian plane facing the zenith renders as 1).

    Returns:
        (height, width, 3) float32 linear radiance.
    """
    v = (np.arange(height) + 0.5) / height
    u = (np.arange(width) + 0.5) / width
    theta = v * np.pi                                   # from +y
    phi = u * 2 * np.pi
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(th) * np.sin(ph), np.cos(th), -np.sin(th) * np.cos(ph)], -1)  # envmap.cpp mapping
    elev = np.pi / 2 - th
    zenith = np.array([0.25, 0.45, 1.0], np.float32)
    horizon = np.array([1.0, 0.97, 0.92], np.float32)
    ground = np.array([0.12, 0.11, 0.10], np.float32)
    t = np.sqrt(np.clip(np.sin(elev), 0, 1))[..., None]
    sky = np.where(elev[..., None] > 0, horizon * (1 - t) + zenith * t, ground)
    se, sp = math.radians(sun_elevation_deg), sun_u * 2 * math.pi
    st = math.pi / 2 - se
    sd = np.array([math.sin(st) * math.sin(sp), math.cos(st), -math.sin(st) * math.cos(sp)])
    ang = np.arccos(np.clip(d @ sd, -1, 1))
    sun = np.exp(-0.5 * (ang / math.radians(sun_sigma_deg)) ** 2)[..., None] * np.array([1.0, 0.95, 0.85])
    domega = (np.sin(th) * (np.pi / height) * (2 * np.pi / width))[..., None]
    cos_up = np.clip(d[..., 1], 0, None)[..., None]
    e_sky = (sky * cos_up * domega).sum((0, 1)).mean()
    e_sun = (sun * cos_up * domega).sum((0, 1)).mean()
    img = sky * ((1 - sun_fraction) / e_sky) + sun * (sun_fraction / e_sun)
    return (img * np.pi).astype(np.float32)


def sky_envmap_path(width: int = 256, height: int = 128) -> Path:
    """Path of the procedural sky EXR in :func:`cache_dir`, written on first use."""
    path = cache_dir() / f"sky_v1_{width}x{height}.exr"
    if not path.is_file():
        mi = _mi()
        with atomic_path(path) as tmp:
            mi.Bitmap(procedural_sky(width, height)).write(str(tmp))
    return path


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
    from ..backend import mitsuba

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
        variant: Mitsuba variant (default: :func:`tilegen_mi.backend.default_variant`).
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
            raise ValueError(f"res must be positive, got {res}")
        self.spp = int(spp)
        if self.spp < 1:
            raise ValueError(f"spp must be >= 1, got {spp}")
        self.seed = int(seed)
        self.max_depth = int(max_depth)
        self._calls = 0
        self.scene_params = self._scene_arguments(scene_params, integrator)
        try:
            self.scene = self.mi.load_file(str(self.scene_path), **self.scene_params)
        except Exception as e:  # Mitsuba raises RuntimeError with the parser's message
            raise ValueError(f"cannot load scene {self.scene_path} with {self.scene_params}: {e}") from e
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
            raise ValueError(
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
            raise ValueError(f"scene {self.scene_path.name} declares no parameter(s) {unknown}; "
                             f"declared: {sorted(declared)}")
        args = {k: str(v) for k, v in given.items()}
        auto = {}
        if "res" in declared and self.res is not None:
            auto["res"] = str(self.res)
        if "spp" in declared:
            auto["spp"] = str(self.spp)
        if "integrator" in declared and isinstance(integrator, str) and integrator in INTEGRATORS:
            auto["integrator"] = integrator
        light = args.get("light", declared.get("light"))
        if light is not None and "light" in declared:
            lf = self.scene_path.parent / "lights" / f"{light}.xml"
            if "$light" in self.scene_path.read_text() and not lf.is_file():
                have = sorted(p.stem for p in (self.scene_path.parent / "lights").glob("*.xml"))
                raise ValueError(f"unknown light {light!r}: {lf} does not exist (available: {have})")
        merged = {**declared, **auto, **args}
        text = _scene_text(self.scene_path, merged)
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
            raise ValueError("integrator 'prb_basic' renders black with point lights and gives zero gradients; "
                             "use 'direct' or 'prb'")
        if integrator not in INTEGRATORS:
            raise ValueError(f"unknown integrator {integrator!r}; expected one of {INTEGRATORS}, a dict or an "
                             "mi.Integrator")
        if integrator == "direct":
            all_delta = all(mi.has_flag(e.flags(), mi.EmitterFlags.Delta) for e in self.scene.emitters())
            return mi.load_dict({"type": "direct", "emitter_samples": 1, "bsdf_samples": 0 if all_delta else 1})
        if integrator == "direct_projective":
            return mi.load_dict({"type": "direct_projective"})
        return mi.load_dict({"type": integrator, "max_depth": self.max_depth})

    def _set_film(self, size_wh: tuple[int, int]) -> None:
        if self.film_key is None:
            raise ValueError(f"scene {self.scene_path} has no film size parameter; cannot change the resolution")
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
        raise ValueError(f"n must be >= 1, got {n}")
    key = (n, int(res), int(spp), integrator, tuple(sorted((k, str(v)) for k, v in scene_params.items())))
    r = _TILED_CACHE.get(key)
    if r is None:
        params = {"tile": n, "wrap": "repeat", **scene_params}
        r = MitsubaRenderer("preview", res=res, spp=spp, integrator=integrator, **params)
        _TILED_CACHE[key] = r
    return r(material, seed=seed, light_scale=light_scale)


def available_lights(scene=None) -> list[str]:
    """Names of the light files next to a scene (``lights/*.xml``)."""
    return sorted(p.stem for p in (resolve_scene(scene).parent / "lights").glob("*.xml"))


def available_bsdfs(scene=None) -> list[str]:
    """Names of the material model files next to a scene (``bsdfs/*.xml``)."""
    return sorted(p.stem for p in (resolve_scene(scene).parent / "bsdfs").glob("*.xml"))


__all__ = ["MitsubaRenderer", "render_tiled", "TEXTURE_ROLES", "check_texture", "to_hwc", "procedural_sky",
           "sky_envmap_path", "write_placeholder_textures", "resolve_scene", "scene_defaults", "cache_dir",
           "available_lights", "available_bsdfs"]

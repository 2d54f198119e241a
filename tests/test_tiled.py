"""Tiled synthesis (tilegen_mi.nets.tiled): equal to the untiled maps, periodic, bounded receptive field;
memory estimates and tile choice (tilegen_mi.nets.memory)."""
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from tilegen_mi.errors import InputError
from tilegen_mi.nets import load_generator
from tilegen_mi.nets import memory, tiled
from tilegen_mi.paths import weights_dir
from tilegen_mi.system.memory import available_memory_bytes

from test_nets import G_cond, G_core, G_uncond  # noqa: F401  (shared fixtures)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Many small crops: one intra-op thread is faster (and far faster on a loaded machine)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _shipped(name):
    if not (weights_dir() / f"{name}.safetensors").is_file():
        pytest.skip(f"no shipped {name} model")
    return load_generator(name)[0].eval()


def _inputs(G, b, size, seed=0):
    g = torch.Generator().manual_seed(seed)
    h, w = size
    pattern = (torch.rand(b, 1, h, w, generator=g) > 0.5).float() if G.cfg.conditional else None
    ws = G.mapping_forward(torch.randn(b, G.z_dim, generator=g))
    return ws, pattern, G.make_noise(b, size, generator=g)


def _max_diff(G, size, tiles, b=2, seed=0):
    ws, pattern, noise = _inputs(G, b, size, seed)
    with torch.no_grad():
        ref = G.synthesis(ws, pattern, noise, size=size)
    diffs = []
    for t in tiles:
        x = tiled.synthesize_tiled(G, ws, pattern, noise, size=size, tile=t)
        assert x.shape == ref.shape and x.dtype == torch.float32
        diffs.append(float((x - ref).abs().max()))
    return diffs


@pytest.mark.parametrize("which", ["G_cond", "G_uncond", "G_core"])
def test_tiled_equals_untiled_tiny(request, which):
    """Several tile sizes, with edge tiles cut short (160 / 48, 96 / 48 ...), non-square, batch 2."""
    G = request.getfixturevalue(which)
    assert tiled.tile_quantum(G) == 8
    assert all(d <= 1e-5 for d in _max_diff(G, (160, 96), [24, 40, 64])), which


def test_tiled_equals_untiled_shipped_tile():
    G = _shipped("tile")
    assert tiled.receptive_radius(G) == 161 and tiled.default_margin(G) == 192
    d = _max_diff(G, (448, 320), [256, 192], b=1)
    assert max(d) <= 1e-5, d


def test_tiled_equals_untiled_shipped_stone():
    G = _shipped("stone")
    assert tiled.receptive_radius(G) == 45 and tiled.default_margin(G) == 48
    d = _max_diff(G, (384, 256), [96, 128], b=1)
    assert max(d) <= 1e-5, d


def test_phase_computed_once_on_the_whole_pattern(G_cond, monkeypatch):
    calls = []
    orig = G_cond.pattern_phase

    def counting(pattern, noise=None):
        calls.append(tuple(pattern.shape))
        return orig(pattern, noise)

    monkeypatch.setattr(G_cond, "pattern_phase", counting)
    ws, pattern, noise = _inputs(G_cond, 1, (128, 128))
    tiled.synthesize_tiled(G_cond, ws, pattern, noise, tile=32)
    assert calls == [(1, 1, 128, 128)]
    # an explicit phase is used as given, as in synthesis
    ph = torch.tensor([[3, 5]])
    with torch.no_grad():
        ref = G_cond.synthesis(ws, pattern, noise, phase=ph)
    x = tiled.synthesize_tiled(G_cond, ws, pattern, noise, tile=48, phase=ph)
    assert float((x - ref).abs().max()) <= 1e-5


def test_tiled_output_is_exactly_periodic(G_cond, G_uncond):
    """Tiled synthesis of a 2x2-repeated input is the 2x2 repetition of the small output."""
    ws, p, noise = _inputs(G_cond, 1, (64, 64))
    with torch.no_grad():
        small = G_cond.synthesis(ws, p, noise)
    big = tiled.synthesize_tiled(G_cond, ws, p.repeat(1, 1, 2, 2), [n.repeat(1, 1, 2, 2) for n in noise], tile=48)
    assert float((big - small.repeat(1, 1, 2, 2)).abs().max()) <= 1e-5
    ws, _, noise = _inputs(G_uncond, 1, (64, 64))
    with torch.no_grad():
        small = G_uncond.synthesis(ws, None, noise, size=64)
    big = G_uncond.synthesis_tiled(ws, None, [n.repeat(1, 1, 2, 2) for n in noise], size=128, tile=32)
    assert float((big - small.repeat(1, 1, 2, 2)).abs().max()) <= 1e-5


@pytest.mark.parametrize("which", ["G_cond", "G_uncond", "G_core", "tile", "stone"])
def test_receptive_radius_is_exact(request, which):
    """NaN in the last row of every input (pattern, spatial latent, noise) reaches exactly the first
    ``receptive_radius`` output rows across the wrap-around (and no more than that beyond its own footprint
    on the other side): the bound is tight."""
    G = _shipped(which) if which in ("tile", "stone") else request.getfixturevalue(which)
    r = tiled.receptive_radius(G)
    h = 256
    while h < 2 * r + 64:  # the rows reached across the wrap-around and the input's own footprint stay apart
        h *= 2
    ws, pattern, noise = _inputs(G, 1, (h, h))
    if G.phase_aligned:  # the network reads full-resolution fields at its layer stride
        noise = [n[..., ::f, ::f] for n, f in zip(noise, G.layer_noise_strides())]
    footprint = 1
    for t in ([pattern] if pattern is not None else []) + noise:
        t[..., -1, :] = float("nan")
        footprint = max(footprint, h // t.shape[-2])
    with torch.no_grad():
        x = G.synthesis_network(ws, pattern, noise, (h, h), None if G.cfg.conditional else (0, 0))
    rows = torch.isnan(x).any(dim=(0, 1, 3)).nonzero().flatten().tolist()
    assert max(v for v in rows if v < h // 2) + 1 == r
    assert min(v for v in rows if v >= h // 2) >= h - footprint - r


def test_margin_below_radius_is_wrong_and_refused(G_uncond):
    ws, _, noise = _inputs(G_uncond, 1, (128, 128))
    with torch.no_grad():
        ref = G_uncond.synthesis(ws, None, noise, size=128)
    q = tiled.tile_quantum(G_uncond)
    small = tiled.default_margin(G_uncond) - q
    assert small < tiled.receptive_radius(G_uncond)
    x = tiled.synthesize_tiled(G_uncond, ws, None, noise, size=128, tile=32, margin=small, _check_margin=False)
    assert float((x - ref).abs().max()) > 1e-3
    with pytest.raises(InputError, match="margin"):
        tiled.synthesize_tiled(G_uncond, ws, None, noise, size=128, tile=32, margin=small)


def test_bad_arguments_raise_input_error(G_cond):
    ws, p, noise = _inputs(G_cond, 1, (64, 64))
    for kw, name in [(dict(tile=12), "tile"), (dict(tile=0), "tile"), (dict(margin=20), "margin"),
                     (dict(margin=-8), "margin"), (dict(dtype=torch.int32), "dtype"),
                     (dict(out=torch.empty(1, 5, 32, 32)), "out"),
                     (dict(out=torch.empty(1, 5, 64, 64, dtype=torch.float64)), "out")]:
        with pytest.raises(InputError, match=name) as e:
            tiled.synthesize_tiled(G_cond, ws, p, noise, tile=kw.pop("tile", 16), **kw)
        assert "\n" not in str(e.value)
    with pytest.raises(InputError, match="size"):
        tiled.synthesize_tiled(G_cond, ws, torch.ones(1, 1, 36, 36), None, tile=16)
    with pytest.raises(InputError, match="pattern"):
        tiled.synthesize_tiled(G_cond, ws, None, None, size=64, tile=16)


def test_preallocated_low_precision_output(G_cond):
    ws, p, noise = _inputs(G_cond, 2, (96, 64))
    with torch.no_grad():
        ref = G_cond.synthesis(ws, p, noise)
    buf = torch.full((2, 5, 96, 64), -1.0, dtype=torch.float16)
    x = tiled.synthesize_tiled(G_cond, ws, p, noise, tile=32, out=buf)
    assert x is buf and float((x.float() - ref).abs().max()) <= 1e-3
    u8 = tiled.synthesize_tiled(G_cond, ws, p, noise, tile=32, dtype=torch.uint8)
    assert u8.dtype == torch.uint8 and int((u8.int() - torch.round(ref * 255).int()).abs().max()) <= 1
    # a tile covering the image is one untiled run, also written into the buffer
    assert torch.equal(tiled.synthesize_tiled(G_cond, ws, p, noise, tile=None), ref)


def test_estimate_grows_with_area_and_choose_tile(G_cond):
    e1 = memory.estimate_synthesis_bytes(G_cond, 256)
    e2 = memory.estimate_synthesis_bytes(G_cond, 512)
    assert 3.5 < e2 / e1 < 4.5
    assert memory.estimate_synthesis_bytes(G_cond, 256, batch=3) == 3 * e1
    full = memory.estimate_tiled_bytes(G_cond, 512, 512)
    assert memory.choose_tile(G_cond, 512, full) == 512
    assert memory.choose_tile(G_cond, (512, 256), 10 * full) == 512
    t = memory.choose_tile(G_cond, 512, full // 3)
    assert t < 512 and t % tiled.tile_quantum(G_cond) == 0
    assert memory.estimate_tiled_bytes(G_cond, 512, t) <= full // 3
    assert memory.estimate_tiled_bytes(G_cond, 512, t + tiled.tile_quantum(G_cond)) > full // 3
    with pytest.raises(InputError, match="budget_bytes"):
        memory.choose_tile(G_cond, 512, 1 << 20)
    assert available_memory_bytes() > 0
    assert memory.choose_tile(G_cond, 64) == 64  # default budget: a fraction of the available memory


def test_shipped_4096_estimates_need_tiles():
    """The fault-campaign case: untiled 4096^2 needs several GB, 512-pixel tiles well under 2 GB."""
    G = _shipped("tile")
    assert memory.estimate_synthesis_bytes(G, 4096) > 6 << 30
    assert memory.estimate_tiled_bytes(G, 4096, 512) < 2 << 30
    assert memory.choose_tile(G, 4096, 4 << 30) < 4096


_PEAK = textwrap.dedent("""
    import json, resource, sys, torch
    from tilegen_mi.nets import load_generator
    from tilegen_mi.nets.memory import estimate_synthesis_bytes
    torch.set_num_threads(1)
    G = load_generator(sys.argv[1])[0].eval()
    size = int(sys.argv[2])
    ws = G.mapping_forward(torch.randn(1, G.z_dim))
    with torch.no_grad():
        G.synthesis(ws, size=256)  # warm-up: library initialisation
        base = int(open("/proc/self/statm").read().split()[1]) * 4096
        G.synthesis(ws, size=size)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps({"growth": peak - base, "estimate": estimate_synthesis_bytes(G, size)}))
""")


@pytest.mark.slow  # peak-RSS measurements depend on what else the machine runs
def test_estimate_matches_measured_peak_rss():
    """estimate_synthesis_bytes is within a factor 2 of the peak RSS growth of a child process."""
    _shipped("stone")
    res = subprocess.run([sys.executable, "-c", _PEAK, "stone", "1024"], capture_output=True, text=True,
                         cwd=ROOT, timeout=300, env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout.strip().splitlines()[-1])
    assert 0.5 < r["estimate"] / r["growth"] < 2.0, r


def test_generate_falls_back_to_tiles_when_the_budget_is_short(monkeypatch):
    """`tilegen generate` synthesises in tiles when the whole image would not fit the memory budget, and the
    maps are the same as the untiled ones."""
    from tilegen_mi import generate as gen_mod
    from tilegen_mi.nets import memory

    G, _ = __import__("tilegen_mi.nets", fromlist=["x"]).load_generator("stone")
    torch.set_num_threads(1)
    (_, full, _), = list(gen_mod.generate(G, [3], size=128))
    monkeypatch.setattr(memory, "choose_tile", lambda G, size, **kw: 64)
    (_, tiles, _), = list(gen_mod.generate(G, [3], size=128))
    assert tiles.shape == full.shape and float((tiles - full).abs().max()) < 1e-5

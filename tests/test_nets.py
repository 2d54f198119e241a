"""Properties of the tileable generator / discriminator: periodicity, shift equivariance, growth, I/O."""
import math

import pytest
import torch

from tilegen_mi.nets import GeneratorConfig, TileDiscriminator, TileGenerator, load_generator, save_generator
from tilegen_mi.nets.ops import pointwise_conv, upsample2x
from tilegen_mi.periodic import circular_pad, shift_periodic

SMALL = dict(res=32, start_res=8, enc_bottom=4, z_dim=16, w_dim=16, map_layers=2, channel_base=256,
             channel_max=32)


def _with_noise_weights(G, value=0.7):
    """Give every noise input a non-zero weight so noise handling is actually exercised."""
    for m in G.modules():
        if type(m).__name__ == "NoiseInjection":
            m.weight.data.fill_(value)
    return G


def _brick_pattern(res, rows=4, cols=2, grout=1, offset=True):
    """A periodic running-bond pattern (1 = brick face, 0 = grout) as (1, 1, res, res)."""
    y = torch.arange(res).view(-1, 1)
    x = torch.arange(res).view(1, -1)
    rh, bw = res // rows, res // cols
    row = y // rh
    xs = (x + (row % 2) * (bw // 2 if offset else 0)) % res
    face = ((y % rh) >= grout) & ((xs % bw) >= grout)
    return face.float().view(1, 1, res, res)


@pytest.fixture(scope="module")
def G_cond():
    torch.manual_seed(0)
    return _with_noise_weights(TileGenerator(GeneratorConfig(conditional=True, **SMALL))).eval()


@pytest.fixture(scope="module")
def G_uncond():
    torch.manual_seed(1)
    cfg = GeneratorConfig(conditional=False, out_channels=6, spatial_latent=4, **dict(SMALL, start_res=4))
    return _with_noise_weights(TileGenerator(cfg)).eval()


def test_upsample_is_periodic_interpolation():
    x = torch.randn(2, 3, 8, 6)
    up = upsample2x(x)
    assert up.shape == (2, 3, 16, 12)
    # shifting the input by s shifts the output by exactly 2 s
    assert torch.allclose(upsample2x(torch.roll(x, (3, 1), (2, 3))), torch.roll(up, (6, 2), (2, 3)), atol=1e-6)
    # the documented formula: out[2i] = .75 x[i] + .25 x[i-1], out[2i+1] = .75 x[i] + .25 x[i+1] (mod size)
    rows = torch.empty(2, 3, 16, 6)
    rows[:, :, 0::2] = 0.75 * x + 0.25 * torch.roll(x, 1, 2)
    rows[:, :, 1::2] = 0.75 * x + 0.25 * torch.roll(x, -1, 2)
    ref = torch.empty(2, 3, 16, 12)
    ref[..., 0::2] = 0.75 * rows + 0.25 * torch.roll(rows, 1, 3)
    ref[..., 1::2] = 0.75 * rows + 0.25 * torch.roll(rows, -1, 3)
    assert torch.allclose(up, ref, atol=1e-6)
    assert torch.allclose(up.mean(), x.mean(), atol=1e-6)


def test_upsample_border_is_the_wrapped_padding():
    x = torch.randn(2, 3, 5, 4, dtype=torch.float64)
    assert torch.allclose(upsample2x(x, 1), circular_pad(upsample2x(x), 1), atol=1e-12)
    with pytest.raises(ValueError, match="border"):
        upsample2x(x, 2)


@pytest.mark.parametrize("shape,p", [((2, 3, 6, 5), 1), ((1, 2, 4, 7), 2), ((1, 1, 3, 3), 3)])
def test_circular_pad_matches_torch_and_its_backward_is_the_adjoint(shape, p):
    x = torch.randn(*shape, dtype=torch.float64, requires_grad=True)
    y = circular_pad(x, p)
    assert torch.equal(y, torch.nn.functional.pad(x, (p,) * 4, mode="circular"))
    g = torch.randn_like(y)
    (gx,) = torch.autograd.grad(y, x, g, create_graph=True)
    # <pad(x), g> == <x, fold(g)>: the backward adds every wrapped copy back onto its source pixel
    assert torch.allclose((y * g).sum(), (x * gx).sum())
    assert torch.autograd.gradgradcheck(lambda t: circular_pad(t, p), (x,))


def test_pointwise_conv_equals_conv2d():
    x, w = torch.randn(3, 4, 5, 6, dtype=torch.float64), torch.randn(2, 4, 1, 1, dtype=torch.float64)
    assert torch.allclose(pointwise_conv(x, w), torch.nn.functional.conv2d(x, w))


def test_shift_periodic_integer_and_fraction():
    x = torch.randn(1, 2, 8, 8)
    assert torch.equal(shift_periodic(x, 3, -2), torch.roll(x, (3, -2), (2, 3)))
    half = shift_periodic(x, 0.5, 0)
    assert torch.allclose(half, 0.5 * (x + torch.roll(x, 1, 2)), atol=1e-6)
    assert torch.allclose(half.mean(), x.mean(), atol=1e-6)  # mass preserving


def test_output_shape_range_and_material(G_cond):
    p = _brick_pattern(32).repeat(2, 1, 1, 1)
    with torch.no_grad():
        x = G_cond(torch.randn(2, 16), p)
    assert x.shape == (2, 5, 32, 32)
    assert x.min() >= 0 and x.max() <= 1
    mat = G_cond.to_material(x)
    assert mat.albedo.shape == (2, 3, 32, 32) and mat.metallic is None
    assert mat.height_scale == G_cond.cfg.height_scale
    mat.validate()


def test_exact_periodicity_tiled_input(G_cond, G_uncond):
    """Generating from a 2x2-tiled pattern (with 2x2-tiled noise) gives the 2x2-tiled output exactly."""
    p = _brick_pattern(32)
    z = torch.randn(1, 16)
    noise = G_cond.make_noise(1, 32)
    with torch.no_grad():
        x = G_cond(z, p, noise=noise)
        big = G_cond(z, p.repeat(1, 1, 2, 2), noise=[n.repeat(1, 1, 2, 2) for n in noise])
    assert big.shape[-1] == 64
    assert torch.allclose(big, x.repeat(1, 1, 2, 2), atol=1e-5)
    noise = G_uncond.make_noise(1, 32)
    with torch.no_grad():
        x = G_uncond(z, noise=noise)
        big = G_uncond(z, noise=[n.repeat(1, 1, 2, 2) for n in noise], size=64)
    assert torch.allclose(big, x.repeat(1, 1, 2, 2), atol=1e-5)


def test_seam_statistics_match_interior(G_cond):
    """Wrap-around neighbour differences look like interior neighbour differences (no seam)."""
    p = _brick_pattern(32, rows=4, cols=2)
    with torch.no_grad():
        x = G_cond(torch.randn(4, 16), p.repeat(4, 1, 1, 1))
    # compare the seam column pair against every interior column pair (same number of samples each)
    col_d = (x[..., 1:] - x[..., :-1]).abs().mean(dim=(0, 1, 2))  # (W-1,)
    seam_c = (x[..., 0] - x[..., -1]).abs().mean()
    row_d = (x[..., 1:, :] - x[..., :-1, :]).abs().mean(dim=(0, 1, 3))
    seam_r = (x[..., 0, :] - x[..., -1, :]).abs().mean()
    assert col_d.min() * 0.5 <= seam_c <= col_d.max() * 1.5
    assert row_d.min() * 0.5 <= seam_r <= row_d.max() * 1.5


@pytest.fixture(scope="module")
def G_core():
    """The conditional network without phase alignment (equivariant to multiples of the stride only)."""
    torch.manual_seed(0)
    return _with_noise_weights(TileGenerator(GeneratorConfig(conditional=True, phase_align=False, **SMALL))).eval()


@pytest.mark.parametrize("which", ["G_cond", "G_core"])
@pytest.mark.parametrize("shift", [(8, 0), (0, 16), (24, 8)])
def test_shift_equivariance_multiples_of_stride(request, which, shift):
    """G(roll(p, s), shift(noise, s)) == roll(G(p, noise), s) for s multiple of the total stride."""
    G = request.getfixturevalue(which)
    stride = G.cfg.total_stride
    assert stride == 8
    dy, dx = shift
    p = _brick_pattern(32)
    z = torch.randn(2, 16)
    noise = G.make_noise(2, 32)
    with torch.no_grad():
        x = G(z, p, noise=noise)
        y = G(z, torch.roll(p, (dy, dx), (2, 3)), noise=G.shift_noise(noise, dy, dx, 32))
    assert torch.allclose(y, torch.roll(x, (dy, dx), (2, 3)), atol=1e-5)


def test_network_alone_is_not_equivariant_at_odd_shifts(G_core):
    """Without phase alignment an (untrained) net is not equivariant at odd shifts, so the exactness of the
    aligned generator below is the alignment's doing and the test is not vacuous."""
    p = _brick_pattern(32)
    z = torch.randn(1, 16)
    noise = G_core.make_noise(1, 32)
    with torch.no_grad():
        x = G_core(z, p, noise=noise)
        y = G_core(z, torch.roll(p, (3, 5), (2, 3)), noise=G_core.shift_noise(noise, 3, 5, 32))
    assert (y - torch.roll(x, (3, 5), (2, 3))).abs().mean() > 1e-3


def test_pattern_phase_is_shift_covariant(G_cond):
    """phase(roll(p, r)) == phase(p) + r (mod stride) for random grey and binary patterns."""
    g = torch.Generator().manual_seed(3)
    s = G_cond.cfg.total_stride
    pats = torch.cat([torch.rand(4, 1, 32, 32, generator=g),
                      (torch.rand(4, 1, 32, 32, generator=g) > 0.5).float(), _brick_pattern(32)])
    base = G_cond.pattern_phase(pats)
    assert base.shape == (9, 2) and base.dtype == torch.int64
    assert int(base.min()) >= 0 and int(base.max()) < s
    for _ in range(6):
        dy, dx = (int(v) for v in torch.randint(0, 32, (2,), generator=g))
        moved = G_cond.pattern_phase(torch.roll(pats, (dy, dx), (2, 3)))
        assert torch.equal(moved, (base + torch.tensor([dy, dx])) % s)


def test_phase_aligned_generator_is_equivariant_to_every_integer_shift(G_cond):
    """L_shift == 0 at arbitrary integer shifts (not only multiples of the stride), batch of patterns."""
    assert G_cond.phase_aligned
    g = torch.Generator().manual_seed(5)
    p = torch.cat([_brick_pattern(32), _brick_pattern(32, rows=2, cols=4), torch.rand(1, 1, 32, 32, generator=g)])
    z = torch.randn(3, 16, generator=g)
    noise = G_cond.make_noise(3, 32, generator=g)
    assert all(n.shape[-2:] == (32, 32) for n in noise)  # full-resolution noise fields
    with torch.no_grad():
        x = G_cond(z, p, noise=noise)
        for _ in range(5):
            dy, dx = (int(v) for v in torch.randint(1, 32, (2,), generator=g))
            y = G_cond(z, torch.roll(p, (dy, dx), (2, 3)), noise=G_cond.shift_noise(noise, dy, dx, 32))
            assert torch.allclose(y, torch.roll(x, (dy, dx), (2, 3)), atol=1e-5), (dy, dx)


def test_fixed_phase_argument(G_cond):
    """An explicit phase equal to the computed one gives the same output; another phase a different one."""
    p = _brick_pattern(32)
    z = torch.randn(1, 16)
    noise = G_cond.make_noise(1, 32)
    ph = G_cond.pattern_phase(p)
    ws = G_cond.mapping_forward(z)
    with torch.no_grad():
        a = G_cond.synthesis(ws, p, noise)
        b = G_cond.synthesis(ws, p, noise, phase=ph)
        c = G_cond.synthesis(ws, p, noise, phase=(ph + 3) % 8)
    assert torch.equal(a, b)
    assert (a - c).abs().mean() > 1e-4
    with pytest.raises(ValueError, match="phase"):
        G_cond.synthesis(ws, p, noise, phase=torch.zeros(2, 2, dtype=torch.int64).repeat(2, 1))


@pytest.mark.parametrize("shift", [0, 3])
def test_encoded_start_features_reproduce_synthesis(G_cond, shift):
    """``start=G.encode(pattern, phase)`` (the capture's once-per-capture encoder pass) gives exactly the maps
    of a full synthesis with that phase, at any phase, and gradients still reach ws and the noise."""
    p = torch.roll(_brick_pattern(32), shift, 3)
    noise = [n.requires_grad_(True) for n in G_cond.make_noise(1, 32)]
    ws = G_cond.mapping_forward(torch.randn(1, 16)).detach().requires_grad_(True)
    ph = G_cond.pattern_phase(p, noise[0])
    with torch.no_grad():
        start = G_cond.encode(p, ph)
        full = G_cond.synthesis(ws, p, noise, phase=ph)
    fast = G_cond.synthesis(ws, p, noise, phase=ph, start=start)
    assert torch.allclose(fast, full, atol=1e-6)
    fast.sum().backward()
    assert ws.grad.abs().sum() > 0 and all(n.grad is not None for n in noise)
    with pytest.raises(ValueError, match="phase"):
        G_cond.encode(p)


def test_larger_pattern_gives_larger_output(G_cond, G_uncond):
    p = _brick_pattern(64, rows=8, cols=4)
    with torch.no_grad():
        x = G_cond(torch.randn(1, 16), p)
        u = G_uncond(torch.randn(1, 16), size=(64, 96))
    assert x.shape == (1, 5, 64, 64)
    assert u.shape == (1, 6, 64, 96)
    with pytest.raises(ValueError, match="multiple"):
        G_cond(torch.randn(1, 16), torch.ones(1, 1, 36, 36))


def test_unconditional_spatial_latent_breaks_repetition(G_uncond):
    """Grown unconditional outputs with fresh noise do not simply repeat the training-size tile."""
    with torch.no_grad():
        u = G_uncond(torch.randn(1, 16), size=64)
    tl, br = u[..., :32, :32], u[..., 32:, 32:]
    assert (tl - br).abs().mean() > 1e-3


def test_scale_field_is_linear_in_the_field(G_uncond, G_cond):
    """scale_field(s): the start grid becomes const + bias + s * (projected field); s = 0 makes the output
    independent of the field; s = 1 changes nothing; a conditional model is refused with a message."""
    import copy

    from tilegen_mi.errors import InputError

    z = torch.randn(1, 16)
    noise = G_uncond.make_noise(1, 32, generator=torch.Generator().manual_seed(1))
    other = [torch.randn_like(noise[0])] + noise[1:]
    with torch.no_grad():
        ref = G_uncond(z, noise=noise)
        assert torch.equal(copy.deepcopy(G_uncond).scale_field(1.0)(z, noise=noise), ref)
        off = copy.deepcopy(G_uncond).scale_field(0.0)
        assert torch.equal(off(z, noise=noise), off(z, noise=other))
        half = copy.deepcopy(G_uncond).scale_field(0.5)
        assert torch.allclose(half(z, noise=noise), G_uncond(z, noise=[0.5 * noise[0]] + noise[1:]), atol=1e-6)
    with pytest.raises(InputError, match="no spatial latent field"):
        copy.deepcopy(G_cond).scale_field(0.5)


def test_truncation_and_w_avg(G_cond):
    G = TileGenerator(GeneratorConfig(conditional=True, **SMALL))
    G.train()
    z = torch.randn(64, 16)
    G.mapping_forward(z)
    assert G.w_avg.abs().sum() > 0  # tracked in training mode
    G.eval()
    before = G.w_avg.clone()
    ws = G.mapping_forward(z, truncation=0.0)
    assert torch.equal(G.w_avg, before)  # not updated in eval mode
    assert torch.allclose(ws, before.expand_as(ws))
    assert ws.shape == (64, G.num_ws, 16)


def test_gradients_reach_ws_and_noise(G_cond):
    p = _brick_pattern(32)
    ws = G_cond.mapping_forward(torch.randn(1, 16)).detach().requires_grad_(True)
    noise = [n.requires_grad_(True) for n in G_cond.make_noise(1, 32)]
    x = G_cond.synthesis(ws, p, noise)
    x.square().mean().backward()
    assert ws.grad is not None and ws.grad.abs().sum() > 0
    assert all(n.grad is not None and n.grad.abs().sum() > 0 for n in noise)


def test_discriminator_shapes_and_pattern_channel():
    D = TileDiscriminator(res=32, in_channels=6, channel_base=256, channel_max=32)
    out = D(torch.rand(4, 5, 32, 32), torch.rand(4, 1, 32, 32))
    assert out.shape == (4,) and torch.isfinite(out).all()
    with pytest.raises(ValueError, match="expects"):
        D(torch.rand(4, 5, 32, 32))


def test_generator_file_round_trip(tmp_path, G_uncond):
    path = tmp_path / "stone.safetensors"
    save_generator(path, G_uncond, {"kimg": 1.5})
    assert path.with_suffix(".json").is_file()
    G2, meta = load_generator(path)
    assert meta["kimg"] == 1.5 and meta["config"]["conditional"] is False
    z = torch.randn(2, 16)
    noise = G_uncond.make_noise(2, 32)
    with torch.no_grad():
        assert torch.equal(G_uncond(z, noise=noise), G2(z, noise=noise))
    assert torch.equal(G2.w_avg, G_uncond.w_avg)


def test_load_generator_errors(tmp_path, monkeypatch):
    monkeypatch.setenv("TILEGEN_WEIGHTS", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="tilegen train"):
        load_generator("stone")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match="bad.safetensors"):
        load_generator(bad)


@pytest.mark.parametrize("name", ["tile", "leather", "stone", "metal"])
def test_shipped_generators_load(name):
    """Every shipped model loads by class name, produces valid periodic maps and has a class height scale."""
    from tilegen_mi.paths import weights_dir

    if not (weights_dir() / f"{name}.safetensors").is_file():
        pytest.skip(f"no shipped {name} model")
    G, meta = load_generator(name)
    assert G.cfg.material_class == name
    size = G.cfg.res
    pattern = _brick_pattern(size, rows=8, cols=4) if G.cfg.conditional else None
    with torch.no_grad():
        x = G(torch.randn(2, G.z_dim), pattern, size=size)
    assert x.shape == (2, 6 if name == "metal" else 5, size, size)
    G.to_material(x).validate()
    assert math.isfinite(meta.get("kimg", 0.0))

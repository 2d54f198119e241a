"""Feature extractors, Gram matrices and the style distance."""
import pickle

import pytest
import torch
import torch.nn.functional as F

from tilegen_mi import features as feat


@pytest.fixture(autouse=True)
def _no_env_weights(monkeypatch):
    monkeypatch.delenv(feat.VGG19_WEIGHTS_ENV, raising=False)


def _img(seed, size=48, b=1):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(b, 3, size, size, generator=g)
    return torch.nn.functional.avg_pool2d(x, 3, 1, 1)  # a little spatial structure


def test_default_is_weight_free_filterbank():
    ex = feat.get_extractor()
    assert isinstance(ex, feat.FilterBank) and feat.DEFAULT_EXTRACTOR == "filterbank"
    assert all(not p.requires_grad for p in ex.parameters())
    assert feat.get_extractor() is ex  # cached


@pytest.mark.parametrize("name,size", [("filterbank", 64), ("random-multiscale", 32)])
def test_style_distance_properties(name, size):
    ex = feat.get_extractor(name)
    a, b = _img(0, size), _img(1, size)
    assert float(feat.style_distance(a, a, ex)) == pytest.approx(0.0, abs=1e-9)
    d_ab = feat.style_distance(a, b, ex)
    assert d_ab.shape == (1,) and float(d_ab) > 0
    assert float(feat.style_distance(b, a, ex)) == pytest.approx(float(d_ab), rel=1e-5)
    # batch against a single target broadcasts, one distance per item
    d = feat.style_distance(torch.cat([a, b]), a, ex)
    assert d.shape == (2,) and float(d[0]) < 1e-4 * float(d_ab) and float(d[1]) == pytest.approx(float(d_ab), rel=1e-4)


def test_vgg19_random_runs_on_small_images():
    ex = feat.get_extractor("vgg19-random")
    a, b = _img(0, 32), _img(1, 32)
    assert len(ex(a)) == 5
    assert float(feat.style_distance(a, b, ex, scales=(1.0, 0.25))) > 0


def test_gram_definition():
    f = torch.randn(2, 4, 5, 6)
    (g,) = feat.gram_matrices([f])
    m = f.reshape(2, 4, 30)
    assert torch.allclose(g, m @ m.transpose(1, 2) / 30)
    assert torch.allclose(g, g.transpose(1, 2))


def test_gram_and_mean_gradients_match_the_explicit_formula():
    f = torch.randn(2, 3, 4, 5, dtype=torch.float64, requires_grad=True)
    g, mu = feat.gram_and_mean(f)
    m = f.reshape(2, 3, 20)
    assert torch.allclose(g, m @ m.transpose(1, 2) / 20) and torch.allclose(mu, m.mean(2))
    # one output alone, both together, and a second derivative through the backward
    assert torch.autograd.gradcheck(lambda x: feat.gram_and_mean(x)[0], (f,))
    assert torch.autograd.gradcheck(lambda x: feat.gram_and_mean(x)[1], (f,))
    assert torch.autograd.gradcheck(lambda x: feat.gram_and_mean(x)[0].sin().sum() + feat.gram_and_mean(x)[1].exp().sum(), (f,))
    assert torch.autograd.gradgradcheck(lambda x: feat.gram_and_mean(x)[0], (f,))


def test_filterbank_statistics_equal_centred_moments():
    """The bank's channel standard deviations come from the Gram diagonal; they equal the centred formula."""
    ex = feat.FilterBank().freeze()
    x = _img(4, 64)
    for f in ex(x):
        stats = ex._level_stats(f)
        b, c = f.shape[:2]
        m = f.reshape(b, c, -1)
        sd = torch.sqrt((m - m.mean(2, keepdim=True)).square().mean(2) + 1e-8)
        from tilegen_mi.features.filterbank import _STAT_WEIGHTS
        assert torch.allclose(stats[:, -c:], sd * _STAT_WEIGHTS["std"], rtol=1e-4, atol=1e-5)


def test_filterbank_is_translation_invariant_for_circular_shifts():
    ex = feat.FilterBank(padding="circular").freeze()  # the periodic variant (default pads by reflection)
    a = _img(3, 64)
    shifted = torch.roll(a, (8, 16), dims=(2, 3))  # multiples of the pyramid's 2**3
    d = feat.style_distance(a, shifted, ex, scales=(1.0,))
    assert float(d) < 1e-6 * float(feat.style_features(a, ex, (1.0,)).abs().mean())


def test_filterbank_style_vector_layout_and_v1():
    ex = feat.get_extractor("filterbank")
    x = _img(6, 64, b=2)
    fs = ex(x)
    c = ex.channels
    assert all(f.shape[1] == c for f in fs)
    v = ex.style_vector(x)
    assert v.shape == (2, len(fs) * (c * c + 2 * c))
    # the earlier bank stays available by name and is the plain Gram vector of its feature maps
    v1 = feat.get_extractor("filterbank-v1")
    assert isinstance(v1, feat.FilterBank) and v1.name == "filterbank-v1" and not v1.moments
    ref = torch.cat([g.flatten(1) for g in feat.gram_matrices(v1(x))], 1)
    assert torch.allclose(v1.style_vector(x), ref)
    assert torch.allclose(feat.style_features(x, v1, (1.0,)), ref)


def test_style_features_of_a_plain_module_are_gram_entries():
    conv = torch.nn.Conv2d(3, 4, 3, padding=1)
    x = _img(7, 32)
    with torch.no_grad():
        got = feat.style_features(x, lambda t: [conv(t)], scales=(1.0,))
        ref = feat.gram_matrices([conv(x)])[0].flatten(1)
    assert torch.allclose(got, ref)


def test_filterbank_moments_are_periodic_and_differentiable_with_circular_padding():
    ex = feat.FilterBank(padding="circular").double().freeze()
    a = _img(8, 64).double().requires_grad_(True)
    shifted = torch.roll(a.detach(), (24, 40), dims=(2, 3))  # multiples of the pyramid's 2**3
    with torch.no_grad():
        va, vs = feat.style_features(a, ex, (1.0,)), feat.style_features(shifted, ex, (1.0,))
    assert float((va - vs).abs().max()) < 1e-9 * float(va.abs().mean())
    (g,) = torch.autograd.grad(feat.style_distance(a, _img(9, 64).double(), ex).sum(), a)
    assert torch.isfinite(g).all() and float(g.abs().sum()) > 0


def test_style_distance_gradient_matches_finite_differences():
    ex = feat.FilterBank().double()
    a = _img(4, 32).double().requires_grad_(True)
    b = _img(5, 32).double()
    d = feat.style_distance(a, b, ex)
    (g,) = torch.autograd.grad(d.sum(), a)
    v = torch.randn(a.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    eps = 1e-5
    with torch.no_grad():
        fd = (feat.style_distance(a + eps * v, b, ex) - feat.style_distance(a - eps * v, b, ex)) / (2 * eps)
    assert float((g * v).sum()) == pytest.approx(float(fd), rel=1e-4, abs=1e-10)


def test_similar_textures_are_closer_than_different_ones():
    """Two crops of one random texture are closer than crops of textures of different colour/scale."""
    g = torch.Generator().manual_seed(0)
    fine = torch.rand(1, 3, 128, 128, generator=g) * torch.tensor([0.9, 0.4, 0.2]).view(1, 3, 1, 1)
    coarse = torch.nn.functional.interpolate(torch.rand(1, 3, 16, 16, generator=g), size=128, mode="bilinear")
    ex = feat.get_extractor()
    a, b = fine[..., :64, :64], fine[..., 64:, 64:]
    c = coarse[..., :64, :64]
    assert float(feat.style_distance(a, b, ex)) < 0.5 * float(feat.style_distance(a, c, ex))


# ---------------------------------------------------------------------------------------------
# torchvision-layout VGG19 weights from a local file
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def vgg_source():
    return feat.VGG19Features(random_seed=123).freeze()


def _features_equal(a, b, x):
    fa, fb = a(x), b(x)
    return len(fa) == len(fb) == 5 and all(torch.allclose(p, q) for p, q in zip(fa, fb))


@pytest.mark.parametrize("fmt", ["pth", "safetensors", "pth-unprefixed"])
def test_vgg19_loads_torchvision_state_dict(tmp_path, vgg_source, fmt):
    sd = vgg_source.state_dict()
    assert "features.0.weight" in sd and "features.34.weight" in sd  # torchvision key layout
    if fmt == "pth":
        path = tmp_path / "vgg19.pth"
        torch.save({**sd, "classifier.0.weight": torch.zeros(2, 2)}, path)  # full vgg19 dicts have a classifier
    elif fmt == "pth-unprefixed":
        path = tmp_path / "vgg19_features.pth"
        torch.save(vgg_source.features.state_dict(), path)  # vgg19().features.state_dict() keys: "0.weight"
    else:
        from safetensors.torch import save_file

        path = tmp_path / "vgg19.safetensors"
        save_file({k: v.contiguous() for k, v in sd.items()}, str(path))
    ex = feat.get_extractor("vgg19", weights=path)
    assert isinstance(ex, feat.VGG19Features)
    assert _features_equal(ex, vgg_source, torch.rand(1, 3, 32, 32))


def test_vgg19_weights_from_environment(tmp_path, vgg_source, monkeypatch):
    path = tmp_path / "env_vgg19.pth"
    torch.save(vgg_source.state_dict(), path)
    monkeypatch.setenv(feat.VGG19_WEIGHTS_ENV, str(path))
    ex = feat.get_extractor()
    assert isinstance(ex, feat.VGG19Features)
    assert _features_equal(ex, vgg_source, torch.rand(1, 3, 32, 32))


class _Evil:
    def __reduce__(self):
        return (print, ("this must never run",))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_vgg19_bad_weights_give_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="TILEGEN_VGG19_WEIGHTS"):
        feat.get_extractor("vgg19")
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        feat.get_extractor("vgg19", weights=tmp_path / "missing.pth")
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="junk.pth"):
        feat.get_extractor("vgg19", weights=junk)
    evil = tmp_path / "evil.pth"
    evil.write_bytes(pickle.dumps({"features.0.weight": _Evil()}))
    with pytest.raises(ValueError, match="evil.pth"):  # weights_only refuses arbitrary objects
        feat.get_extractor("vgg19", weights=evil)
    small = tmp_path / "vgg16ish.pth"
    torch.save({"features.0.weight": torch.zeros(64, 3, 3, 3), "features.0.bias": torch.zeros(64)}, small)
    with pytest.raises(ValueError, match="missing"):
        feat.get_extractor("vgg19", weights=small)
    with pytest.raises(ValueError, match="unknown feature extractor"):
        feat.get_extractor("resnet")


def test_extractor_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        feat.get_extractor()(torch.rand(1, 1, 32, 32))


@pytest.mark.parametrize("filtering", ["separable", "fft"])
@pytest.mark.parametrize("padding", ["reflect", "circular"])
def test_filterbank_fast_filtering_matches_direct_convolution(padding, filtering):
    """The separable and the FFT Gabor passes give the 2-D convolutions' features, statistics and gradients."""
    x = _img(10, 64, b=2)
    fast = feat.FilterBank(padding=padding, filtering=filtering).freeze()
    slow = feat.FilterBank(padding=padding, filtering="direct").freeze()
    for a, b in zip(fast(x), slow(x)):
        assert a.shape == b.shape and float((a - b).abs().max()) < 1e-4 * float(b.abs().max())
    va, vb = feat.style_features(x, fast), feat.style_features(x, slow)
    assert float((va - vb).abs().max()) < 1e-4 * float(vb.abs().mean())
    xa = x.clone().requires_grad_(True)
    xb = x.clone().requires_grad_(True)
    (ga,) = torch.autograd.grad(feat.style_features(xa, fast).sum(), xa)
    (gb,) = torch.autograd.grad(feat.style_features(xb, slow).sum(), xb)
    assert float((ga - gb).abs().max()) < 1e-3 * float(gb.abs().max())


def test_filterbank_shared_pyramid_equals_one_pyramid_per_halving():
    """With halving rescales the shared pyramid gives exactly the per-rescale statistics of 2x2-mean
    rescales (same layout and length as the general path), and gradients agree."""
    x = _img(11, 64, b=2)
    ex = feat.FilterBank().freeze()
    scales = feat.DEFAULT_SCALES
    shared = feat.style_features(x, ex, scales)

    def per_rescale(img):
        return torch.cat([ex.style_vector(F.avg_pool2d(img, round(1 / s)) if s < 1 else img) for s in scales], 1)

    ref = per_rescale(x)
    assert shared.shape == ref.shape
    assert float((shared - ref).abs().max()) < 1e-5 * float(ref.abs().max())
    general = feat.FeatureExtractor.style_statistics(ex, x, scales)  # antialiased bilinear rescales
    assert general.shape == shared.shape
    assert float((general - shared).abs().mean()) < 0.05 * float(general.abs().mean())
    xa, xb = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    (ga,) = torch.autograd.grad(feat.style_features(xa, ex, scales).sum(), xa)
    (gb,) = torch.autograd.grad(per_rescale(xb).sum(), xb)
    assert float((ga - gb).abs().max()) < 1e-4 * float(gb.abs().max())
    # a size the deepest halving does not divide takes the general path (same layout)
    odd = _img(12, 66)
    assert torch.equal(feat.style_features(odd, ex, scales), feat.FeatureExtractor.style_statistics(ex, odd, scales))

"""The Material container and height -> normal conversion."""
import pytest
import torch

from tilegen_mi.maps import Material, height_to_normal

torch.set_num_threads(1)


def test_normal_of_periodic_height_is_periodic(rng):
    h = torch.rand(2, 1, 16, 20, generator=rng)
    n = height_to_normal(h, 10.0)
    rolled = height_to_normal(torch.roll(h, (3, 7), dims=(2, 3)), 10.0)
    assert torch.equal(torch.roll(n, (3, 7), dims=(2, 3)), rolled)
    assert torch.allclose(n.norm(dim=1), torch.ones(2, 16, 20), atol=1e-6)


def test_normal_conventions_and_orientation():
    # height rising to the right (+x) and towards the bottom rows (+row): the normal leans to -x; in GL (y up)
    # a surface rising downwards leans up (+y), in DX the y component flips
    x = torch.arange(8.0).view(1, 1, 1, 8).expand(1, 1, 8, 8) / 8
    y = torch.arange(8.0).view(1, 1, 8, 1).expand(1, 1, 8, 8) / 8
    n_gl = height_to_normal(y, 4.0, "gl")[..., 3:5, 3:5]
    n_dx = height_to_normal(y, 4.0, "dx")[..., 3:5, 3:5]
    assert (n_gl[:, 1] > 0).all() and torch.allclose(n_gl[:, 1], -n_dx[:, 1])
    nx = height_to_normal(x, 4.0)[..., 3:5, 3:5]
    assert (nx[:, 0] < 0).all()
    flat = height_to_normal(torch.full((1, 1, 4, 4), 0.3), 10.0)
    assert torch.equal(flat[:, 2], torch.ones(1, 4, 4)) and flat[:, :2].abs().max() == 0
    with pytest.raises(ValueError, match="convention"):
        height_to_normal(x, 1.0, "yz")


def test_normal_gradients_per_batch_scale():
    h = torch.rand(2, 1, 6, 6, dtype=torch.float64, requires_grad=True)
    s = torch.tensor([3.0, 9.0], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: height_to_normal(a, b), (h, s))


def test_channels_round_trip_and_validation(rng):
    x = torch.rand(3, 6, 8, 8, generator=rng)
    m = Material.from_channels(x, height_scale=5.0, material_class="metal")
    assert torch.equal(m.stack_channels(), x) and m.metallic is not None and m.batch == 3
    assert Material.from_channels(x[:, :5]).metallic is None
    m.validate()
    with pytest.raises(ValueError, match="roughness"):
        m.replace(roughness=m.roughness + 2).validate()
    with pytest.raises(ValueError, match="NaN"):
        m.replace(height=m.height * float("nan")).validate()
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        Material(torch.rand(1, 2, 4, 4), torch.rand(1, 1, 4, 4), torch.rand(1, 1, 4, 4))
    with pytest.raises(ValueError, match="disagree"):
        Material(torch.rand(1, 3, 4, 4), torch.rand(1, 1, 4, 5), torch.rand(1, 1, 4, 4))
    with pytest.raises(ValueError, match="class"):
        Material.constant(material_class="wood")


def test_indexing_keeps_per_material_height_scale(rng):
    m = Material.from_channels(torch.rand(3, 5, 4, 4, generator=rng), height_scale=torch.tensor([1.0, 2.0, 3.0]))
    one = m[1]
    assert one.batch == 1 and float(one.height_scale) == 2.0
    assert torch.equal(one.normal(), m.normal()[1:2])
    assert float(m[-1].height_scale) == 3.0 and m[0:2].height_scale.tolist() == [1.0, 2.0]
    with pytest.raises(IndexError):
        m[3]


def test_tile_and_roll_are_lossless(rng):
    m = Material.from_channels(torch.rand(1, 5, 8, 8, generator=rng))
    t = m.tile(2)
    assert t.size == (16, 16) and torch.equal(t.albedo[..., 8:, 8:], m.albedo)
    assert torch.equal(m.roll(3, 5).roll(-3, -5).height, m.height)
    # the tiled normal map equals the tiled normal map of one tile (no seam)
    assert torch.equal(t.normal(), m.normal().repeat(1, 1, 2, 2))

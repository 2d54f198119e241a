"""Procedural training data: periodicity, determinism, ranges, pattern conventions, augmentation, I/O."""
import json

import pytest
import torch

from tilegen_mi.tiling import channel_seam_ratios

from tilegen_mi.data import FolderDataset, ProceduralDataset, augment, sample_batch, sample_material
from tilegen_mi.data.patterns import validate_pattern
from tilegen_mi.maps.images import load_pattern
from tilegen_mi.classes import CLASSES

RES = 64
SEEDS = list(range(16))


@pytest.fixture(scope="module")
def batches():
    torch.set_num_threads(1)
    return {c: sample_batch(c, SEEDS, res=RES) for c in CLASSES}


def _all_channels(maps, pat):
    return torch.cat([maps, pat], 1) if pat is not None else maps


def roll_half_rank(x: torch.Tensor) -> torch.Tensor:
    """Roll by half, so the old seam becomes the centre column (row) pair, then rank it.

    Returns, per channel, the mean over samples and both axes of the fraction of the other neighbour pairs
    whose mean absolute difference is below the old seam's: about 0.5 when the seam is like any interior
    pair (a periodic map; structure is placed at random positions), 1.0 when it is the roughest pair.
    """
    ranks = []
    for ax in (2, 3):
        n = x.shape[ax]
        r = torch.roll(x, n // 2, dims=ax)
        d = (r.narrow(ax, 1, n - 1) - r.narrow(ax, 0, n - 1)).abs()
        d = d.mean(dim=5 - ax)  # (B, C, n-1): mean over the other axis
        centre = d[..., n // 2 - 1: n // 2]
        others = torch.cat([d[..., : n // 2 - 1], d[..., n // 2:]], -1)
        ranks.append(((others < centre).float().mean(-1) + 0.5 * (others == centre).float().mean(-1)))
    return torch.stack(ranks).mean(dim=(0, 1))


def test_seam_statistics_detect_non_periodic_maps(rng):
    # a smooth but non-periodic field (a ramp plus low-frequency noise) must fail the checks
    y = torch.linspace(0, 1, RES)
    ramp = (y[None, None, :, None] + 0.1 * y[None, None, None, :]).expand(4, 1, RES, RES)
    assert channel_seam_ratios(ramp).item() > 10
    assert roll_half_rank(ramp).item() > 0.95
    # and a periodic random field passes them
    from tilegen_mi.data.noise import fbm

    f = fbm(rng, RES, beta=1.5, batch=8)[:, None]
    assert channel_seam_ratios(f).item() < 1.6 and roll_half_rank(f).item() < 0.75


@pytest.mark.parametrize("cls", CLASSES)
def test_every_map_is_periodic(batches, cls):
    maps, pat = batches[cls]
    x = _all_channels(maps, pat)
    r = channel_seam_ratios(x)
    assert (r < 2.0).all(), f"{cls}: seam/interior ratio per channel {r.tolist()}"
    rk = roll_half_rank(x)
    assert (rk < 0.8).all(), f"{cls}: roll-by-half seam rank per channel {rk.tolist()}"
    # the tiled 2x2 material has no seam either (the material container's tile())
    mat, _ = sample_material(cls, 3, RES)
    t = mat.tile(2).stack_channels()
    assert torch.equal(t[..., :RES, :RES], t[..., RES:, RES:])


@pytest.mark.parametrize("cls", CLASSES)
def test_deterministic_and_seed_dependent(cls):
    a, pa = sample_material(cls, 11, 48)
    b, pb = sample_material(cls, 11, 48)
    c, _ = sample_material(cls, 12, 48)
    assert torch.equal(a.stack_channels(), b.stack_channels())
    if pa is not None:
        assert torch.equal(pa, pb)
    assert not torch.equal(a.stack_channels(), c.stack_channels())
    m, p = sample_batch(cls, [11, 12], res=48)
    assert torch.equal(m[0:1], a.stack_channels())
    # a generator gives reproducible batches
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    assert torch.equal(sample_batch(cls, g1, batch=2, res=32)[0], sample_batch(cls, g2, batch=2, res=32)[0])


@pytest.mark.parametrize("cls", CLASSES)
def test_ranges_and_container(batches, cls):
    maps, pat = batches[cls]
    assert maps.shape == (len(SEEDS), 6 if cls == "metal" else 5, RES, RES)
    assert torch.isfinite(maps).all() and maps.min() >= 0 and maps.max() <= 1
    assert (pat is not None) == (cls in ("tile", "leather"))
    mat, p = sample_material(cls, 0, RES)
    mat.validate()
    assert mat.material_class == cls and (mat.metallic is not None) == (cls == "metal")
    assert 0 < mat.height_scale < 20
    # no degenerate (constant) maps across the batch: albedo, height and roughness all vary
    assert (maps.flatten(2).std(-1)[:, :5].mean(0) > 1e-3).all()


def test_metal_metallic_and_roughness_covary():
    # rust and paint are dielectric and rough, bare metal is metallic and smoother
    maps, _ = sample_batch("metal", list(range(40)), res=32)
    m, r = maps[:, 5].flatten(1), maps[:, 4].flatten(1)
    mixed = (m.min(1).values < 0.2) & (m.max(1).values > 0.8)
    assert mixed.sum() >= 3, "expected some painted/rusty samples with both metal and non-metal regions"
    for i in torch.nonzero(mixed).flatten():
        assert r[i][m[i] < 0.2].mean() > r[i][m[i] > 0.8].mean()


def test_tile_pattern_matches_height(batches):
    maps, pat = batches["tile"]
    h = maps[:, 3:4]
    assert torch.all((pat == 0) | (pat == 1)), "tile pattern must be binary"
    for i in range(len(SEEDS)):
        grout, brick = pat[i] < 0.5, pat[i] > 0.5
        assert grout.any() and brick.any()
        assert h[i][grout].max() < h[i][brick].min(), "grout must be lower than every brick pixel"
    frac = pat.mean(dim=(1, 2, 3))
    assert (frac > 0.45).all() and (frac < 0.99).all()


def test_tile_colour_pattern():
    mat, cp = sample_material("tile", 4, RES, pattern_mode="color")
    _, bp = sample_material("tile", 4, RES)
    assert cp.shape == (1, 3, RES, RES)
    assert torch.all(cp[bp.expand_as(cp) < 0.5] == 0)
    # per-brick mean: brick pixels of the colour pattern average to the albedo average over those pixels
    sel = bp[0, 0] > 0.5
    assert torch.allclose(cp[0][:, sel].mean(1), mat.albedo[0][:, sel].mean(1), atol=1e-4)
    with pytest.raises(ValueError):
        sample_material("stone", 0, 32, pattern_mode="color")


def test_leather_pattern_conventions_and_drive(batches):
    maps, pat = batches["leather"]
    for i in range(len(SEEDS)):
        st = validate_pattern("leather", pat[i])
        assert 0.8 < st["median"] < 0.95 and st["min"] < 0.6
        # dark folds of the pattern are grooves of the height map
        h = maps[i, 3]
        folds, bg = pat[i, 0] < 0.5, pat[i, 0] > 0.85
        assert h[folds].mean() < h[bg].mean() - 0.05


@pytest.mark.parametrize("cls", ["tile", "leather"])
def test_generated_patterns_validate(batches, cls):
    _, pat = batches[cls]
    for i in range(len(SEEDS)):
        validate_pattern(cls, pat[i])
    with pytest.raises(ValueError, match="inverted"):
        validate_pattern(cls, 1 - pat[0] if cls == "tile" else 0.1 * pat[0])


def test_real_patterns_follow_the_same_conventions(photos_dir):
    man = json.loads((photos_dir / "manifest.json").read_text())
    files = sorted({(e["class"], p) for e in man["photos"] for p in e.get("patterns", [])})
    assert files
    leather_dir = photos_dir / "patterns" / "leather"
    files += [("leather", str(p.relative_to(photos_dir))) for p in sorted(leather_dir.glob("*.png"))[:12]]
    for cls, rel in files:
        p = load_pattern(photos_dir / rel, size=128)
        assert p.shape == (1, 1, 128, 128)
        validate_pattern(cls, p[0], name=rel)


def test_augment_deterministic_periodic_and_joint():
    maps, pat = sample_batch("tile", [1], res=RES)
    a1 = augment("tile", maps[0], pat[0], torch.Generator().manual_seed(3))
    a2 = augment("tile", maps[0], pat[0], torch.Generator().manual_seed(3))
    assert torch.equal(a1[0], a2[0]) and torch.equal(a1[1], a2[1])
    m, p = a1
    assert m.min() >= 0 and m.max() <= 1
    grout, brick = p[0] < 0.5, p[0] > 0.5
    assert m[3][grout].max() < m[3][brick].min(), "roll must move maps and pattern together"
    # leather allows rotations: over several draws some outputs are rotated, all still periodic
    lm, lp = sample_batch("leather", [2], res=RES)
    outs = [augment("leather", lm[0], lp[0], torch.Generator().manual_seed(s)) for s in range(8)]
    x = torch.stack([torch.cat(o, 0) for o in outs])
    assert (channel_seam_ratios(x) < 1.6).all()


def test_datasets_and_cli_round_trip(tmp_path):
    ds = ProceduralDataset("metal", res=32, length=5, seed=1)
    it = ds[2]
    assert set(it) == {"maps"} and it["maps"].shape == (6, 32, 32)
    assert torch.equal(ds[2]["maps"], it["maps"])
    tl = ProceduralDataset("tile", res=32, length=4, seed=0, augment=False)[1]
    assert tl["pattern"].shape == (1, 32, 32)
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    assert batch["maps"].shape == (2, 6, 32, 32)

    from tilegen_mi.cli import main

    out = tmp_path / "leather_ds"
    assert main(["dataset", "leather", "--count", "3", "--res", "32", "--seed", "7", "--out", str(out),
                 "--no-sheet"]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["class"] == "leather" and man["count"] == 3 and len(man["files"]) == 3
    fd = FolderDataset(out)
    assert len(fd) == 3
    item = fd[0]
    ref_m, ref_p = sample_batch("leather", [man["seeds"][0]], res=32)
    assert torch.allclose(item["maps"], ref_m[0], atol=2e-3)  # float16 storage
    assert torch.allclose(item["pattern"], ref_p[0], atol=2e-3)
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        FolderDataset(tmp_path / "nowhere")


@pytest.mark.slow
def test_realism_check_runs(photos_dir, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "realism.json"
    r = subprocess.run([sys.executable, str(root / "scripts" / "realism_check.py"), "--samples", "3", "--res", "128",
                        "--json", "--out", str(out)], capture_output=True, text=True, timeout=600)
    res = json.loads(out.read_text())
    assert set(res["table"]) == set(CLASSES) and r.returncode == (0 if res["pass"] else 1)

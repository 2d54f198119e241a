"""Training loop: smoke test, checkpoint round trip, bit-exact resume, option handling, CLI."""
import argparse
import dataclasses
import json
import math
from pathlib import Path

import pytest
import torch

from tilegen_mi import training as T
from tilegen_mi.training.options import COMMAND_LINE
from tilegen_mi.nets.checkpoint import load_generator, load_tensors

TINY = dict(res=16, batch=4, cache_size=8, channel_base=64, channel_max=16, z_dim=8, w_dim=8, map_layers=1,
            start_res=4, enc_bottom=4, spatial_latent=2, log_every=2, snap_min=1e9, r1_every=2,
            shift_every=2, sample_count=2)


def _opts(cls="tile", **kw):
    return T.TrainingOptions.for_class(cls, procedural=True, **{**TINY, **kw, "r1_gamma": 0.01})


def _stand_in_bank(opts, n=8):
    """Exactly periodic stand-in data (sinusoids with integer frequencies; stripes as the pattern)."""
    g = torch.Generator().manual_seed(0)
    r = opts.res
    yy, xx = torch.meshgrid(torch.arange(r), torch.arange(r), indexing="ij")
    maps, pats = [], []
    for i in range(n):
        f = 1 + i % 3
        ph = torch.rand(opts.out_channels, 1, 1, generator=g) * 6.283
        m = 0.5 + 0.4 * torch.sin(6.283 * f * (xx + yy) / r + ph)
        maps.append(m)
        pats.append(((yy // (r // 4)) % 2).float()[None])
    return T.MapBank(torch.stack(maps), torch.stack(pats) if opts.conditional else None, 3.0)


def _run(tmp_path, name, opts, iters, resume=False):
    out = tmp_path / name
    if not (out / "data_cache.safetensors").exists():
        out.mkdir(parents=True, exist_ok=True)
        _stand_in_bank(opts).save(out / "data_cache.safetensors")
    return T.train(opts.copy(), out, resume=resume, max_iters=iters, quiet=True), out


def test_shift_loss_trains_network_without_phase_alignment(tmp_path):
    """With --no-phase-align the paper's L_shift term is computed and logged (finite, non-zero)."""
    last, out = _run(tmp_path, "tile_core", _opts("tile", phase_align=False), 4)
    lines = [json.loads(s) for s in (out / "stats.jsonl").read_text().splitlines()]
    vals = [ln["L_shift"] for ln in lines if "L_shift" in ln]
    assert vals and all(math.isfinite(v) and v > 0 for v in vals)
    G, _ = load_generator(out)
    assert not G.phase_aligned


@pytest.mark.parametrize("cls", ["tile", "metal"])
def test_smoke_finite_losses_and_outputs(tmp_path, cls):
    opts = _opts(cls)
    last, out = _run(tmp_path, cls, opts, 4)
    assert last["iteration"] == 4
    for k in ("loss_D", "loss_G"):
        assert math.isfinite(last[k])
    lines = [json.loads(s) for s in (out / "stats.jsonl").read_text().splitlines()]
    assert [ln["it"] for ln in lines] == [2, 4]
    assert all(ln["img_s"] > 0 for ln in lines)
    if cls == "tile":  # phase-aligned: exactly equivariant, the shift loss is skipped
        assert not any("L_shift" in ln for ln in lines) and any("r1" in ln for ln in lines)
    assert (out / "samples" / "latest.png").is_file()
    saved = json.loads((out / "options.json").read_text())
    assert saved["material_class"] == cls and saved["height_scale"] == 3.0
    G, meta = load_generator(out)  # run folder -> G_ema
    assert meta["iteration"] == 4 and G.cfg.material_class == cls
    assert G.cfg.out_channels == (6 if cls == "metal" else 5)


def test_training_changes_weights_and_tracks_w_avg(tmp_path):
    opts = _opts("tile")
    bank = _stand_in_bank(opts)
    tr = T.Trainer(opts.copy(), bank)
    before = {k: v.clone() for k, v in tr.G.state_dict().items()}
    for _ in range(3):
        tr.step()
    after = tr.G.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before if "weight" in k)
    assert tr.G.w_avg.abs().sum() > 0
    assert torch.equal(tr.G_ema.w_avg, tr.G.w_avg)


def test_checkpoint_round_trip(tmp_path):
    opts = _opts("leather")
    tr = T.Trainer(opts.copy(), _stand_in_bank(opts))
    tr.step()
    tr.save(tmp_path)
    tr2 = T.Trainer(opts.copy(), _stand_in_bank(opts))
    tr2.load(tmp_path)
    for a, b in [(tr.G, tr2.G), (tr.G_ema, tr2.G_ema), (tr.D, tr2.D)]:
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert tr2.it == 1 and tr2.nimg == opts.batch
    assert torch.equal(tr.gen.get_state(), tr2.gen.get_state())
    sa, sb = tr.optG.state_dict(), tr2.optG.state_dict()
    assert all(torch.equal(sa["state"][i]["exp_avg_sq"], sb["state"][i]["exp_avg_sq"]) for i in sa["state"])
    meta = json.loads((tmp_path / "checkpoint.json").read_text())
    assert meta["format"] == "tilegen_mi.train.v1" and meta["iteration"] == 1
    tensors, _ = load_tensors(tmp_path / "checkpoint.safetensors")
    assert any(k.startswith("optD.") for k in tensors)


@pytest.mark.parametrize("cls,extra,replaced", [("tile", {}, 0),
                                                ("stone", {"bank_refresh": 700.0}, 16)])  # 2.8 items per step
def test_resume_is_bit_exact(tmp_path, cls, extra, replaced):
    """6 steps straight == 3 steps + (restart from the checkpoint) + 3 steps, for every tensor; a refreshing
    bank (here twice round the 8-item bank) is rebuilt on resume from its replacement count."""
    opts = _opts(cls, **extra)
    _run(tmp_path, "straight", opts, 6)
    _run(tmp_path, "split", opts, 3)
    _run(tmp_path, "split", opts, 6, resume=True)
    a, ma = load_tensors(tmp_path / "straight" / "checkpoint.safetensors")
    b, mb = load_tensors(tmp_path / "split" / "checkpoint.safetensors")
    assert ma["iteration"] == mb["iteration"] == 6
    assert ma["bank_replaced"] == mb["bank_replaced"] == replaced
    assert a.keys() == b.keys()
    diff = [k for k in a if not torch.equal(a[k], b[k])]
    assert diff == []
    # and the resumed run really trained: weights differ from the 3-step state
    lines = (tmp_path / "split" / "stats.jsonl").read_text().splitlines()
    assert [json.loads(s)["it"] for s in lines] == [2, 4, 6]


def test_resume_with_another_ema_half_life_changes_only_g_ema(tmp_path):
    """--ema-kimg on resume is a recipe change: G, D and their optimisers train exactly as without it, G_ema
    follows the new half-life from the resumed iteration on, and options.json records the change."""
    from tilegen_mi.training.options import COMMAND_LINE, resolve_options

    opts = _opts("stone", ema_rampup=0.0)
    _run(tmp_path, "same", opts, 3)
    _run(tmp_path, "same", opts, 6, resume=True)
    _, out = _run(tmp_path, "longer", opts, 3)
    args = argparse.Namespace(material_class="stone", out=str(out), resume=True, data=None, procedural=True,
                              from_state=None, **{k: None for k in COMMAND_LINE})
    o = resolve_options(argparse.Namespace(**{**vars(args), "ema_kimg": opts.ema_kimg * 8}))
    assert o.ema_kimg == opts.ema_kimg * 8 and o.recipe_changes == [{"options": {"ema_kimg": o.ema_kimg}}]
    T.train(o, out, resume=True, max_iters=6, quiet=True)
    a, _ = load_tensors(tmp_path / "same" / "checkpoint.safetensors")
    b, _ = load_tensors(out / "checkpoint.safetensors")
    differ = {k.split(".")[0] for k in a if not torch.equal(a[k], b[k])}
    assert differ == {"G_ema"}
    d = json.loads((out / "options.json").read_text())
    assert d["ema_kimg"] == o.ema_kimg and d["recipe_changes"][0]["options"] == {"ema_kimg": o.ema_kimg}
    with pytest.raises(ValueError, match="--ema-kimg must be a positive"):
        resolve_options(argparse.Namespace(**{**vars(args), "ema_kimg": 0.0}))


def test_resume_with_another_mbstd_group_changes_what_d_sees(tmp_path):
    """--mbstd-group on resume is a recipe change: the state loads unchanged (the layer has no weights), the
    discriminator then compares groups of the new size (its logits on one batch change), options.json records
    the change, and a group that does not divide the batch is accepted with a notice."""
    from tilegen_mi.training.options import COMMAND_LINE, resolve_options
    from tilegen_mi.training.trainer import Trainer

    opts = _opts("stone", batch=4)
    _, out = _run(tmp_path, "run", opts, 2)
    t, meta = load_tensors(out / "checkpoint.safetensors")
    args = argparse.Namespace(material_class="stone", out=str(out), resume=True, data=None, procedural=True,
                              from_state=None, **{k: None for k in COMMAND_LINE})
    o = resolve_options(argparse.Namespace(**{**vars(args), "mbstd_group": 2}))
    assert o.mbstd_group == 2 and o.recipe_changes == [{"options": {"mbstd_group": 2}}]
    bank = _stand_in_bank(opts)
    before, after = Trainer(opts.copy(), bank), Trainer(o.copy(), bank)
    before.load_state(t, meta)
    after.load_state(t, meta)
    assert before.D.mbstd.group == 4 and after.D.mbstd.group == 2
    x = bank.maps[:4].float() + 0.3 * torch.randn(4, *bank.maps.shape[1:], generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        assert not torch.allclose(before.D(x, None), after.D(x, None))
    T.train(o, out, resume=True, max_iters=4, quiet=True)
    d = json.loads((out / "options.json").read_text())
    assert d["mbstd_group"] == 2 and d["recipe_changes"][0]["options"] == {"mbstd_group": 2}
    assert any("uses groups of 3" in n for n in _opts("stone", batch=6, mbstd_group=4).validate())
    with pytest.raises(ValueError, match="--mbstd-group must be a positive"):
        resolve_options(argparse.Namespace(**{**vars(args), "mbstd_group": 0}))


def test_repeat_loss_trains_unconditional_models_and_is_a_recipe_change(tmp_path):
    """--repeat-weight: L_repeat (how much samples drawn at twice the training size repeat their layout 2x2) is
    logged in [0, 1] when on and absent when off, its gradient reaches the generator, it may be switched on when
    resuming (a recorded recipe change), and a conditional class refuses it with a one-line error."""
    from tilegen_mi.errors import InputError
    from tilegen_mi.training.options import COMMAND_LINE, resolve_options
    from tilegen_mi.training.trainer import Trainer

    opts = _opts("stone", repeat_weight=1.0, repeat_every=1)
    _, out = _run(tmp_path, "rep", opts, 2)
    lines = [json.loads(ln) for ln in (out / "stats.jsonl").read_text().splitlines()]
    vals = [ln["L_repeat"] for ln in lines if "L_repeat" in ln]
    assert vals and all(0.0 <= v <= 1.0 for v in vals)
    _, off = _run(tmp_path, "off", _opts("stone"), 2)
    assert not any("L_repeat" in ln for ln in (off / "stats.jsonl").read_text().splitlines())

    t = Trainer(opts.copy(), _stand_in_bank(opts))
    loss = t.repeat_loss()
    assert loss.ndim == 0 and float(loss.detach()) > 0  # a fresh generator's tiled start grid repeats
    loss.backward()
    assert sum(float(p.grad.abs().sum()) for p in t.G.parameters() if p.grad is not None) > 0

    args = argparse.Namespace(material_class="stone", out=str(off), resume=True, data=None, procedural=True,
                              from_state=None, **{k: None for k in COMMAND_LINE})
    o = resolve_options(argparse.Namespace(**{**vars(args), "repeat_weight": 0.5}))
    assert o.repeat_weight == 0.5 and o.recipe_changes == [{"options": {"repeat_weight": 0.5}}]
    with pytest.raises(InputError, match="--repeat-weight applies to unconditional classes"):
        _opts("tile", repeat_weight=1.0)
    with pytest.raises(InputError, match="--repeat-weight must be >= 0"):
        _opts("stone", repeat_weight=-1.0)


def test_refreshed_bank_is_a_function_of_its_replacement_count():
    """k replacements put item N + k of the stream into slot k mod N; restore() rebuilds any count from the
    initial bank, across wrap-arounds, and every refreshed item is new."""
    opts = _opts("stone", cache_size=3)
    first = T.build_bank(opts)
    live = T.MapBank(first.maps.clone(), None, first.height_scale, first.source)
    for count in [1, 2, 0, 3, 1]:  # 7 replacements: slot 0 twice more, then 1 and 2
        live.refresh(count)
        again = T.MapBank(first.maps.clone(), None, first.height_scale, first.source)
        again.restore(live.replaced)
        assert again.replaced == live.replaced and torch.equal(again.maps, live.maps)
    assert live.replaced == 7 and T.MapBank.held_items(3, 7) == [9, 7, 8] and T.MapBank.held_items(3, 2) == [3, 4, 2]
    item = lambda i: torch.as_tensor(first.source[i]["maps"]).clamp(0, 1).half()  # noqa: E731
    assert torch.equal(live.maps[0], item(3 + 6)) and torch.equal(live.maps[2], item(3 + 5))
    flat = live.maps.flatten(1).float()
    assert all(not torch.equal(flat[i], first.maps.flatten(1)[j].float()) for i in range(3) for j in range(3))
    with pytest.raises(ValueError, match="--procedural"):
        T.MapBank(first.maps.clone()).refresh(1)


def test_bank_refresh_needs_procedural_data(tmp_path):
    with pytest.raises(ValueError, match="--bank-refresh 100 needs --procedural"):
        T.TrainingOptions.for_class("stone", data=str(tmp_path), bank_refresh=100.0)


def test_resolve_options(tmp_path):
    ns = lambda **kw: argparse.Namespace(**{**{k: None for k in COMMAND_LINE}, "data": None, "procedural": False,
                                            "resume": False, "out": str(tmp_path / "r"),
                                            "material_class": "stone", **kw})
    with pytest.raises(ValueError, match="--procedural"):
        T.resolve_options(ns())
    o = T.resolve_options(ns(procedural=True, res=32, batch=4))
    assert o.conditional is False and o.start_res == 4 and o.out_channels == 5
    assert o.r1_gamma == pytest.approx(0.0002 * 32 ** 2 / 4)
    with pytest.raises(FileNotFoundError, match="options.json"):  # no run and no compact state to seed it from
        T.resolve_options(ns(resume=True, from_state=str(tmp_path / "no_state.safetensors")))
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "options.json").write_text(json.dumps(dict(o.to_json(), kimg=1.0)))
    r = T.resolve_options(ns(resume=True, kimg=5.0, res=128))
    assert r.kimg == 5.0 and r.res == 32  # schedule may change, architecture may not
    with pytest.raises(ValueError, match="trained for"):
        T.resolve_options(ns(resume=True, material_class="tile"))


def test_cli_parser_accepts_documented_flags():
    from tilegen_mi.cli import build_parser

    args = build_parser().parse_args(["train", "tile", "--procedural", "--out", "x", "--res", "64", "--kimg", "2",
                                      "--batch", "4", "--resume"])
    assert args.material_class == "tile" and args.res == 64 and args.batch == 4 and args.resume
    args = build_parser().parse_args(["generate", "tile", "--seeds", "0-3", "--size", "256", "--out", "o",
                                      "--truncation", "0.7"])
    assert args.size == 256 and args.truncation == 0.7


def test_export_and_generate_cli(tmp_path, monkeypatch):
    """A run's EMA generator exports to the weights folder and `tilegen generate` writes material folders."""
    from tilegen_mi.cli import main
    from tilegen_mi.maps.io import load_material

    opts = _opts("tile")
    _, out = _run(tmp_path, "run", opts, 2)
    monkeypatch.setenv("TILEGEN_WEIGHTS", str(tmp_path / "weights"))
    assert main(["train", "tile", "--out", str(out), "--export"]) == 0
    assert (tmp_path / "weights" / "tile.safetensors").is_file()
    assert main(["train", "stone", "--out", str(out), "--export", str(tmp_path / "x.safetensors")]) == 2
    gen = tmp_path / "gen"
    assert main(["generate", "tile", "--seeds", "3-4", "--size", "32", "--out", str(gen), "--no-tiled"]) == 0
    folders = sorted(p.name for p in gen.iterdir() if p.is_dir())
    assert folders == ["tile_seed0003", "tile_seed0004"]
    mat = load_material(gen / "tile_seed0003")
    assert mat.size == (32, 32) and mat.material_class == "tile"
    assert (gen / "tile_seed0003" / "flash.png").is_file() and (gen / "tile_seed0003" / "pattern.png").is_file()
    info = json.loads((gen / "generate.json").read_text())
    assert info["pattern"].startswith("procedural") and info["seeds"] == [3, 4]
    # the same seed reproduces the same material
    assert main(["generate", "tile", "--seeds", "3", "--size", "32", "--out", str(tmp_path / "g2"), "--no-tiled"]) == 0
    again = load_material(tmp_path / "g2" / "tile_seed0003")
    assert torch.allclose(again.albedo, mat.albedo, atol=1e-3)


def test_matching_aware_discriminator_term():
    """With mismatch_weight > 0, D also scores real maps paired with another item's pattern."""
    opts = _opts("leather", mismatch_weight=1.0)
    tr = T.Trainer(opts.copy(), _stand_in_bank(opts))
    stats = tr.step()
    assert "D_mismatch" in stats and math.isfinite(stats["D_mismatch"])
    opts = _opts("stone", mismatch_weight=1.0)  # unconditional: no pattern, no term
    assert "D_mismatch" not in T.Trainer(opts.copy(), _stand_in_bank(opts)).step()


def test_folder_dataset_height_scale_follows_manifest_and_resolution(tmp_path):
    """`--data DIR` takes the normal intensity from the dataset's manifest, rescaled to the training
    resolution (it used to fall back to the 512² class value: 8x too steep for a 64² tile dataset)."""
    from tilegen_mi.classes import height_scale_for
    from tilegen_mi.data import FolderDataset
    from tilegen_mi.cli import main as cli_main

    d = tmp_path / "ds"
    assert cli_main(["dataset", "tile", "--count", "3", "--res", "32", "--seed", "0", "--out", str(d)]) == 0
    ds = FolderDataset(d)
    assert ds.height_scale == pytest.approx(height_scale_for("tile", 32))
    opts = _opts("tile", res=16, cache_size=3)
    opts.data, opts.procedural = str(d), False
    bank = T.build_bank(opts)
    assert bank.maps.shape[-1] == 16
    assert bank.height_scale == pytest.approx(height_scale_for("tile", 16))
    with pytest.raises(ValueError, match="holds 'tile' samples"):
        T.build_bank(dataclasses.replace(opts, material_class="stone", conditional=False))


@pytest.mark.parametrize("flag,value,needle", [
    ("--batch", "0", "--batch must be a positive integer"),
    ("--res", "-16", "--res must be a positive integer"),
    ("--res", "24", "--res must be a power of two"),
    ("--res", "8", "--res must be a power of two"),
    ("--kimg", "0", "--kimg must be a positive number"),
    ("--cache-size", "0", "--cache-size must be a positive integer"),
    ("--lr", "-0.1", "--lr must be a positive number"),
    ("--threads", "0", "--threads must be at least 1"),
    ("--bank-refresh", "-1", "--bank-refresh must be >= 0"),
])
def test_bad_option_is_one_line_error(tmp_path, capsys, flag, value, needle):
    from tilegen_mi.cli import main

    out = tmp_path / "r"
    assert main(["train", "stone", "--procedural", "--out", str(out), flag, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("tilegen train: error: ") and needle in err[0]
    assert not (out / "checkpoint.safetensors").exists()


def test_snap_longer_than_run_is_a_notice(tmp_path, capsys):
    ns = argparse.Namespace(**{**{k: None for k in COMMAND_LINE}, "data": None, "procedural": True,
                               "resume": False, "out": str(tmp_path / "r"), "material_class": "stone",
                               "minutes": 2.0, "snap_min": 10.0})
    o = T.resolve_options(ns)
    assert o.snap_min == 10.0 and o.minutes == 2.0
    assert "--snap-min 10 is longer than the --minutes 2 run" in capsys.readouterr().err


def test_options_json_round_trip_keeps_keys_and_order():
    o = _opts("leather")
    o.height_scale = 1.5
    d = o.to_json()
    assert "recipe_changes" not in d and list(d)[-1] == "height_scale"
    again = T.TrainingOptions.from_json(json.loads(json.dumps(d)))
    assert again.to_json() == d and list(again.to_json()) == list(d)
    old = dict(d, some_future_key=3)
    del old["phase_align"]  # a run folder of an older version
    back = T.TrainingOptions.from_json(old)
    assert back.phase_align is True and back.to_json()["some_future_key"] == 3


def test_diverging_run_keeps_its_last_good_checkpoint(tmp_path):
    """A non-finite step is never saved: the run folder keeps a finite, resumable checkpoint (and the previous
    one), and the error names the step and the fix."""
    from tilegen_mi.errors import TrainingDiverged
    from tilegen_mi.training.state import non_finite

    opts = _opts("stone")
    _, out = _run(tmp_path, "div", opts, 4)
    _run(tmp_path, "div", opts, 6, resume=True)  # a second save: the first becomes checkpoint_prev
    assert (out / "checkpoint_prev.safetensors").is_file()
    before = (out / "checkpoint.safetensors").read_bytes()
    with pytest.raises(TrainingDiverged, match=r"non-finite .* at iteration \d+.*--lr"):
        _run(tmp_path, "div", dataclasses.replace(opts, lr=1e12), 40, resume=True)
    assert (out / "checkpoint.safetensors").read_bytes() == before
    t, meta = load_tensors(out / "checkpoint.safetensors")
    assert not non_finite(t) and meta["iteration"] == 6
    last, _ = _run(tmp_path, "div", opts, 8, resume=True)  # still resumable
    assert last["iteration"] == 8


def test_resume_skips_a_poisoned_checkpoint(tmp_path, capsys):
    from tilegen_mi.nets.checkpoint import save_tensors

    opts = _opts("stone")
    _run(tmp_path, "poison", opts, 2)
    _, out = _run(tmp_path, "poison", opts, 4, resume=True)
    t, meta = load_tensors(out / "checkpoint.safetensors")
    k = next(k for k in t if k.startswith("G_ema.") and t[k].is_floating_point())
    t[k] = torch.full_like(t[k], float("nan"))
    save_tensors(out / "checkpoint.safetensors", t, meta)  # what older versions wrote after a NaN step
    last, _ = _run(tmp_path, "poison", opts, 5, resume=True)
    assert last["iteration"] == 5  # continued from checkpoint_prev (iteration 2)
    assert "non-finite" in capsys.readouterr().err


def test_compact_state_round_trip_continues_the_run(tmp_path):
    """--export-state writes a compact state (float16 weights, bfloat16 Adam moments, under half the full
    checkpoint); --resume on an empty folder continues from it at the same iteration."""
    from tilegen_mi.training.state import export_state, load_state_file

    opts = _opts("stone")
    _, out = _run(tmp_path, "full", opts, 4)
    path = export_state(out, tmp_path / "state.safetensors")
    assert path.stat().st_size < 0.75 * (out / "checkpoint.safetensors").stat().st_size  # tiny model: header
    raw, _ = load_tensors(path)
    assert {v.dtype for k, v in raw.items() if k.startswith(("G.", "G_ema.", "D.")) and v.numel() > 1} == {torch.float16}
    assert {v.dtype for k, v in raw.items() if k.startswith("opt") and v.numel() > 1} == {torch.bfloat16}
    t, meta = load_state_file(path)
    full, _ = load_tensors(out / "checkpoint.safetensors")
    k = next(k for k in full if k.startswith("G.") and full[k].numel() > 16)
    assert torch.allclose(t[k], full[k], rtol=2e-3, atol=1e-4) and t[k].dtype == torch.float32
    new = tmp_path / "seeded"
    new.mkdir()
    _stand_in_bank(opts).save(new / "data_cache.safetensors")
    o2 = opts.copy()
    o2.from_state = str(path)
    last = T.train(o2, new, resume=True, max_iters=6, quiet=True)
    assert last["iteration"] == 6
    assert json.loads((new / "options.json").read_text())["from_state"] == str(path)
    # files that are committed or shared name the state by its file name only, not one machine's folder
    _, meta2 = load_state_file(export_state(new, tmp_path / "again.safetensors"))
    assert meta2["options"]["from_state"] == "state.safetensors"
    assert load_tensors(new / "checkpoint.safetensors")[1]["options"]["from_state"] == "state.safetensors"
    assert json.loads((new / "G_ema.json").read_text())["training"]["from_state"] == "state.safetensors"


def test_resume_without_a_run_uses_the_named_state(tmp_path):
    from tilegen_mi.training.state import export_state

    _, out = _run(tmp_path, "src", _opts("stone"), 2)
    path = export_state(out, tmp_path / "s.safetensors")
    args = argparse.Namespace(material_class="stone", out=str(tmp_path / "empty"), resume=True, data=None,
                              procedural=False, from_state=str(path), **{k: None for k in __import__("tilegen_mi.training.options", fromlist=["x"]).COMMAND_LINE})
    o = __import__("tilegen_mi.training.options", fromlist=["x"]).resolve_options(args)
    assert o.from_state == str(path) and o.material_class == "stone" and o.res == _opts("stone").res
    # a learning rate (or loss weight) given with the state is a recipe change from the state's iteration on
    o = __import__("tilegen_mi.training.options", fromlist=["x"]).resolve_options(
        argparse.Namespace(**{**vars(args), "lr": o.lr / 4}))
    assert o.lr == _opts("stone").lr / 4 and o.recipe_changes == [{"options": {"lr": o.lr}}]
    with pytest.raises(FileNotFoundError, match="no compact state"):
        __import__("tilegen_mi.training.options", fromlist=["x"]).resolve_options(argparse.Namespace(**{**vars(args), "from_state": str(tmp_path / "none")}))


def _check_state(path: Path, cls: str, max_mb: int) -> None:
    """A committed compact state: at most ``max_mb`` MB, finite, of class ``cls``, and its options rebuild the
    generator and discriminator it holds."""
    from tilegen_mi.training.state import load_state_file, non_finite
    from tilegen_mi.training.trainer import build_models

    assert path.stat().st_size <= max_mb * 2 ** 20
    t, meta = load_state_file(path)
    assert meta["material_class"] == cls and not non_finite(t)
    opts = T.TrainingOptions.from_json(meta["options"])
    G, D = build_models(opts, opts.height_scale)
    G.load_state_dict({k[2:]: v for k, v in t.items() if k.startswith("G.")})
    D.load_state_dict({k[2:]: v for k, v in t.items() if k.startswith("D.")})


def test_plan_states_are_committed_states_of_their_class():
    """plan.json's "states" (the run in training per class, what gpu_train.sh resumes) point at committed
    compact states of that class, under the 25 MB a committed file may have."""
    root = Path(__file__).resolve().parents[1]
    plan = json.loads((root / "tilegen_mi" / "weights" / "resume" / "plan.json").read_text())
    assert plan["current"] in plan["order"]
    for cls, rel in plan.get("states", {}).items():
        path = root / rel
        assert path.is_file(), f"plan.json states[{cls!r}] = {rel}: no such file"
        _check_state(path, cls, 25)


def test_plan_candidates_are_generators_of_their_class():
    """A gated candidate that plan.json names (``<class>_pilot.candidate.file``) loads as a finite generator of
    that class, under the 25 MB a committed file may have."""
    from tilegen_mi.nets import load_model

    root = Path(__file__).resolve().parents[1]
    plan = json.loads((root / "tilegen_mi" / "weights" / "resume" / "plan.json").read_text())
    named = {v["class"]: v["candidate"]["file"] for v in plan.values() if isinstance(v, dict) and "candidate" in v}
    for cls, rel in named.items():
        path = root / rel
        assert path.is_file() and path.stat().st_size < 25e6, rel
        G, meta = load_model(path)
        assert G.cfg.material_class == cls and meta.get("material_class") == cls
        assert all(torch.isfinite(p).all() for p in G.parameters())


@pytest.mark.parametrize("cls", ["tile", "leather", "stone", "metal"])
def test_committed_state_is_compact_finite_and_resumable(cls):
    """The state committed for a fresh machine: compact (<= 15 MB), finite, of its class, and its options
    rebuild the models it holds."""
    from tilegen_mi.training.state import committed_state_path

    path = committed_state_path(cls)
    if not path.is_file():
        pytest.skip(f"no committed state for {cls}")
    _check_state(path, cls, 15)


def test_resume_switches_noise_to_per_channel_keeping_the_maps(tmp_path):
    """--noise-per-channel on resume: each layer's noise strength (and its Adam moments) is copied to every
    channel, the generator computes the same maps, and the channels then learn apart; there is no way back."""
    from tilegen_mi.errors import InputError
    from tilegen_mi.training.options import resolve_options
    from tilegen_mi.training.trainer import Trainer

    opts = _opts("tile")
    _, out = _run(tmp_path, "layer", opts, 3)
    t, meta = load_tensors(out / "checkpoint.safetensors")
    for k in [k for k in t if k.endswith("noise.weight")]:
        t[k] = t[k] + 0.05  # make the copied strengths matter
    bank = _stand_in_bank(opts)
    per_layer = Trainer(opts.copy(), bank)
    per_layer.load_state(t, meta)
    o2 = opts.copy()
    o2.noise_per_channel = True
    per_channel = Trainer(o2, bank)
    per_channel.load_state(t, meta)
    for a, b in zip(per_layer.G_ema.convs, per_channel.G_ema.convs):
        assert a.noise.weight.ndim == 0 and b.noise.weight.shape == b.bias.shape
        assert torch.equal(b.noise.weight, a.noise.weight.expand_as(b.noise.weight))
    g = torch.Generator().manual_seed(0)
    z = torch.randn(2, per_layer.G.z_dim, generator=g)
    pat = bank.patterns[:2].float()
    noise = per_layer.G.make_noise(2, generator=g)
    with torch.no_grad():
        ref = per_layer.G_ema(z, pat, noise=noise)
        assert torch.allclose(per_channel.G_ema(z, pat, noise=noise), ref, atol=1e-6)
        assert not torch.allclose(per_layer.G_ema(z, pat, noise=[0 * n for n in noise]), ref, atol=1e-4)
    per_channel.step()
    w = per_channel.G.convs[-1].noise.weight.detach()
    assert float(w.max() - w.min()) > 0  # the channels learn apart
    args = argparse.Namespace(material_class="tile", out=str(out), resume=True, data=None, procedural=True,
                              from_state=None, **{k: None for k in COMMAND_LINE})
    o = resolve_options(argparse.Namespace(**{**vars(args), "noise_per_channel": True}))
    assert o.noise_per_channel and o.recipe_changes[-1] == {"options": {"noise_per_channel": True}}
    T.train(o, out, resume=True, max_iters=4, quiet=True)
    with pytest.raises(InputError, match="cannot go back to one per layer"):
        resolve_options(argparse.Namespace(**{**vars(args), "noise_per_channel": False}))


def test_discriminator_tells_script_swaps_parts_of_the_samples(tmp_path, capsys):
    """scripts/discriminator_tells.py: a record per state, deterministic, a figure, a one-line error."""
    import sys

    from tilegen_mi.training.state import export_state

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import discriminator_tells as dt

    _, out = _run(tmp_path, "run", _opts("tile"), 2)
    path = export_state(out, tmp_path / "s.safetensors")
    rec, real, fake, pats = dt.tells(path, 8, batch=4)
    n_convs = len(load_generator(out / "G_ema.safetensors")[0].convs)
    assert rec["kimg"] > 0 and {"swap_albedo", "swap_height", "swap_roughness", "swap_height_detail",
                                "swap_height_layout", f"swap_zero_noise_conv{n_convs - 1}",
                                f"recovered_zero_noise_conv{n_convs - 2}"} <= set(rec)
    assert rec["n_bank"] == 8 and rec["memorised"] is not None
    more = dt.tells(path, 4, batch=4, n_bank=6)[0]  # the bank comparison on its own sample size
    assert more["n_bank"] == 6 and more["real"] == dt.tells(path, 4, batch=4)[0]["real"]
    assert len(rec["noise"]) == len(load_generator(out / "G_ema.safetensors")[0].convs)
    assert fake.shape == real.shape and pats.shape[0] == 8 and 0 <= float(fake.min()) <= float(fake.max()) <= 1
    assert rec == dt.tells(path, 8, batch=4)[0]  # deterministic
    assert dt.main([str(path), "--n", "4", "--figure", str(tmp_path / "f.png")]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["n"] == 4 and (tmp_path / "f.png").is_file()
    assert dt.main([str(tmp_path / "missing.safetensors")]) == 2
    assert "swap_zero_field" not in rec  # a conditional model has no spatial latent field
    assert "real_by_kind" not in rec  # tile items come in no kinds
    _, out = _run(tmp_path, "stone", _opts("stone"), 2)
    srec = dt.tells(export_state(out, tmp_path / "stone.safetensors"), 8, batch=4)[0]
    assert "recovered_zero_field" in srec
    # per kind: the counts add up, the kinds are those of the items at full size, the means pool to "real"
    by = srec["real_by_kind"]
    from tilegen_mi.data import sample_material
    kinds = [sample_material("stone", dt.item_seed(dt.FRESH_SEED, i), 32)[0].meta["kind"] for i in range(8)]
    assert {k: v["n"] for k, v in by.items()} == {k: kinds.count(k) for k in set(kinds)}
    assert abs(sum(v["n"] * v["mean_logit"] for v in by.values()) / 8 - srec["real"]) < 1e-3


def test_average_generators_script_means_every_float_tensor(tmp_path, capsys):
    """scripts/average_generators.py: the mean of every floating-point tensor of one run's generator files;
    one file with --field-scale is its field-scaled copy; one-line errors for a single file without it or files
    of different configurations."""
    import shutil
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import average_generators as ag

    opts = _opts("stone")
    _, out = _run(tmp_path, "run", opts, 2)
    for n in ("safetensors", "json"):
        shutil.copy2(out / f"G_ema.{n}", tmp_path / f"early.{n}")
    _run(tmp_path, "run", opts, 4, resume=True)
    files = [tmp_path / "early.safetensors", out / "G_ema.safetensors"]
    assert ag.main([str(tmp_path / "avg.safetensors")] + [str(f) for f in files]) == 0
    (a, _), (b, _), (m, meta) = (load_tensors(f) for f in files + [tmp_path / "avg.safetensors"])
    assert meta["post_training"] == {"averaged": [str(f) for f in files]}
    assert meta["kimg"] == load_tensors(files[1])[1]["kimg"] and meta["training"] == load_tensors(files[1])[1]["training"]
    assert ag.main([str(tmp_path / "half.safetensors")] + [str(f) for f in files] + ["--field-scale", "0.5"]) == 0
    from tilegen_mi.nets.checkpoint import export_generator
    shipped = load_tensors(export_generator(tmp_path / "half.safetensors", tmp_path / "ship.safetensors"))[1]
    assert shipped["post_training"] == {"averaged": [str(f) for f in files], "field_scale": 0.5}
    assert any(not torch.equal(a[k], b[k]) for k in a)
    assert all(torch.allclose(m[k], (a[k] + b[k]) / 2, atol=1e-7) if a[k].is_floating_point() else torch.equal(m[k], b[k])
               for k in a)
    assert ag.main([str(tmp_path / "x.safetensors"), str(files[0])]) == 2
    assert "--field-scale" in capsys.readouterr().err
    assert ag.main([str(tmp_path / "one.safetensors"), str(files[1]), "--field-scale", "2"]) == 0
    one, one_meta = load_tensors(tmp_path / "one.safetensors")
    assert one_meta["post_training"] == {"averaged": [str(files[1])], "field_scale": 2.0}
    changed = {k for k in b if not torch.equal(one[k], b[k])}
    assert changed and all(k.startswith("latent_proj.") for k in changed)
    _, tile = _run(tmp_path, "tile", _opts("tile"), 2)
    assert ag.main([str(tmp_path / "x.safetensors"), str(files[0]), str(tile / "G_ema.safetensors")]) == 2
    assert "average files of one run only" in capsys.readouterr().err


def test_kind_coverage_counts_each_sample_as_its_nearest_data_kind():
    """scripts/eval_generator.py kind_coverage: samples drawn like the data score the floor's total
    variation; samples of one kind only score 1 - that kind's data share; real stone items carry kinds."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import eval_generator as ev

    g = torch.Generator().manual_seed(0)
    centres = {"a": torch.zeros(8), "b": torch.full((8,), 5.0), "c": torch.full((8,), -5.0)}
    draw = lambda ks: torch.stack([centres[k] + 0.1 * torch.randn(8, generator=g) for k in ks])
    ref_k = ["a"] * 20 + ["b"] * 12 + ["c"] * 8
    floor_k = ["a"] * 18 + ["b"] * 14 + ["c"] * 8
    fr, ff = draw(ref_k), draw(floor_k)
    same = ev.kind_coverage(draw(ref_k), fr, ff, ref_k, floor_k)
    assert same["total_variation"] == 0 and same["samples"] == same["data"] == {"a": 0.5, "b": 0.3, "c": 0.2}
    assert same["nn_accuracy_floor"] == 1 and same["total_variation_floor"] == 0.05
    one = ev.kind_coverage(draw(["b"] * 10), fr, ff, ref_k, floor_k)
    assert one["samples"] == {"a": 0, "b": 1, "c": 0} and one["total_variation"] == 0.7
    # recall per kind: which kinds the samples reach, whatever the nearest-item shares say (2-D, dense clusters)
    pts = lambda c, n: torch.tensor(c) + 0.3 * torch.randn(n, 2, generator=g)
    ref2 = torch.cat([pts([0.0, 0.0], 80), pts([6.0, 0.0], 80)])
    kinds2 = ["a"] * 80 + ["b"] * 80
    both = ev.recall_per_kind(torch.cat([pts([0.0, 0.0], 80), pts([6.0, 0.0], 80)]), ref2, kinds2)
    assert min(both.values()) > 0.8
    # samples beside kind b's items (nearest kind b for the 1-NN rule) but off them: b unreached
    off = torch.cat([pts([0.0, 0.0], 80), pts([4.0, 0.0], 80) * torch.tensor([1.0, 0.1])])
    cov = ev.kind_coverage(off, ref2, ref2, kinds2, kinds2)
    assert cov["samples"]["b"] == 0.5 and cov["recall"]["b"] < 0.1 < 0.8 < cov["recall"]["a"]
    assert cov["recall_floor"] == {"a": 1.0, "b": 1.0} and cov["recall_k"] == 3  # the reference reaches itself
    with pytest.raises(ValueError, match="more than k"):
        ev.recall_per_kind(ref2[:3], ref2, kinds2)
    maps, pats, kinds = ev.heldout_items("stone", 32, 6)
    assert maps.shape == (6, 5, 32, 32) and pats is None and set(kinds) <= {
        "concrete", "granite", "sandstone", "slate", "marble", "plaster"}


def test_eval_field_scale_diagnostic_changes_only_the_field(tmp_path):
    """eval_generator --field-scale: 1 is the plain evaluation, 0 removes the unconditional spatial latent
    field (another KID, recorded), and a model without a field is refused with a message."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import eval_generator as ev

    _, out = _run(tmp_path, "stone", _opts("stone"), 2)
    kw = dict(n_kid=8, n_pat=2, n_z=2, big=False, kid_only=True)
    plain = ev.evaluate("stone", str(out / "G_ema.safetensors"), **kw)
    assert ev.evaluate("stone", str(out / "G_ema.safetensors"), field_scale=1.0, **kw)["kid_filterbank"] == \
        plain["kid_filterbank"] and "field_scale" not in plain
    no_field = ev.evaluate("stone", str(out / "G_ema.safetensors"), field_scale=0.0, **kw)
    assert no_field["field_scale"] == 0.0 and no_field["kid_filterbank"] != plain["kid_filterbank"]
    _, tile = _run(tmp_path, "tile", _opts("tile"), 1)
    with pytest.raises(SystemExit, match="no spatial latent field"):
        ev.evaluate("tile", str(tile / "G_ema.safetensors"), field_scale=0.5, **kw)
    other = ev.evaluate("stone", str(out / "G_ema.safetensors"), seed=1, **kw)
    assert other["seed"] == 1 and other["kid_filterbank"] != plain["kid_filterbank"]  # other samples, same data
    rep = ev.evaluate("stone", str(out / "G_ema.safetensors"), repetition=True, **kw)["repetition"]
    assert rep["size"] == 4 * rep["period"] and -1 <= rep["samples"] <= 1 and -1 <= rep["data"] <= 1
    with pytest.raises(SystemExit, match="conditional"):
        ev.evaluate("tile", str(tile / "G_ema.safetensors"), repetition=True, **kw)
    lk = ev.evaluate("stone", str(out / "G_ema.safetensors"), leakage=True, **kw)["leakage"]
    assert lk["size"] == 256 and lk["n"] == 48
    assert all(0 <= lk[k]["median"] <= 1 and 0 <= lk[k]["mean"] <= 1 for k in ("samples", "data"))
    assert lk["data"]["mean"] > 0 and lk["samples"] != lk["data"]
    with pytest.raises(SystemExit, match="conditional"):
        ev.evaluate("tile", str(tile / "G_ema.safetensors"), leakage=True, **kw)


def test_period_correlation_tells_repeating_layouts():
    """period_correlation: 1 for maps that repeat exactly with the period, about 0 for white noise, lower than
    1 once a non-repeating layout is added, the same for every circular shift, and differentiable."""
    from tilegen_mi.tiling import period_correlation

    g = torch.Generator().manual_seed(0)
    tile = torch.rand(4, 5, 32, 32, generator=g)
    periodic = tile.repeat(1, 1, 4, 4)
    assert float(period_correlation(periodic, 32)) == pytest.approx(1.0, abs=1e-5)
    noise = torch.rand(4, 5, 128, 128, generator=g)
    assert abs(float(period_correlation(noise, 32))) < 0.1
    mixed = periodic + torch.rand(4, 5, 128, 128, generator=g)
    assert 0.2 < float(period_correlation(mixed, 32, cell=1)) < 0.9
    assert float(period_correlation(torch.roll(mixed, (8, 24), (2, 3)), 32)) == pytest.approx(
        float(period_correlation(mixed, 32)), abs=1e-5)
    x = mixed.clone().requires_grad_(True)
    period_correlation(x, 32).backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="multiples of cell"):
        period_correlation(mixed, 30)


def test_pilot_curve_point_of_an_unconditional_model_has_its_repeat(tmp_path):
    """scripts/pilot_train.py: a curve point of an unconditional model carries the repeat of its samples drawn
    larger (``eval_generator --repetition``) beside the data's, next to the KID."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import pilot_train

    _, out = _run(tmp_path, "stone_rep", _opts("stone"), 2)
    args = argparse.Namespace(cls="stone", eval_res=16, n_kid=8, threads=1)
    point = pilot_train._point("tiny", args, tmp_path, out / "G_ema.safetensors", 1.0, 1.0, None)
    assert "eval_error" not in point, point.get("eval_error")
    assert point["kid_filterbank"] is not None
    assert -1.0 <= point["repetition"] <= 1.0 and -1.0 <= point["repetition_data"] <= 1.0


def test_pilot_stop_signal_counts_the_running_segment(tmp_path):
    """scripts/pilot_train.py on SIGTERM: the running segment is asked to stop (SIGTERM forwarded) and its CPU
    time is returned, so the curve counts it; no further segment starts."""
    import sys
    import threading
    import time
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import pilot_train

    child = ("import signal, sys, time\n"
             "signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))\n"
             "t = time.process_time()\n"
             "while time.process_time() - t < 0.3: pass\n"
             "print('busy', flush=True)\n"
             "time.sleep(120)\n")
    log = tmp_path / "train.log"
    got = {}
    runner = threading.Thread(target=lambda: got.update(r=pilot_train.run_segment([sys.executable, "-c", child], log)))
    try:
        runner.start()
        deadline = time.perf_counter() + 120  # until the niced child has burnt its CPU and sleeps (slow when busy)
        while not (log.is_file() and "busy" in log.read_text()) and time.perf_counter() < deadline:
            time.sleep(0.05)
        assert "busy" in log.read_text()
        t0 = time.perf_counter()
        pilot_train._on_stop(15, None)
        runner.join(30)
        assert not runner.is_alive() and time.perf_counter() - t0 < 10
        code, cpu = got["r"]
        assert code == 0 and cpu >= 0.25
        assert pilot_train._STOP["flag"] and pilot_train._STOP["child"] is None
    finally:
        if pilot_train._STOP["child"] is not None:  # not stopped: do not leave it behind
            pilot_train._STOP["child"].kill()
        pilot_train._STOP.update(flag=False, child=None)

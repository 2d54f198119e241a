#!/usr/bin/env python
"""Training pilot: quality per CPU-second of several generator configurations of one class.

Each configuration trains in one ``tilegen train`` process at a time (``nice -n 10``, the given threads and
precision), in segments of ``--segment`` wall minutes, until it has used ``--budget`` CPU-minutes (user +
system time of the training processes, measured with ``wait4``; wall time on a shared machine says little).
After every segment the EMA generator is kept as ``OUT/NAME.snapshots/cpu<seconds>.safetensors`` and its KID is
measured (``scripts/eval_generator.py --kid-only``, held-out procedural data at the capture scale of
``--eval-res``; the evaluation is not counted in the training budget). Configurations run one after another,
never side by side; a configuration already in ``--out`` resumes where it stopped, so a killed pilot
continues. SIGTERM (or SIGINT) stops the pilot without losing training time: the running segment ends at once
with a checkpoint, its snapshot is kept, evaluated and counted like any other, and the pilot exits (a pilot
killed outright loses the CPU time of its unfinished segment from the curve). Prints and writes
``OUT/pilot.json`` (every point of every curve) and ``OUT/pilot.png`` (KID against CPU-hours).

Usage::

    python scripts/pilot_train.py --class tile --out runs/pilot --budget 40 --json
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the options of the 16-channel capture-scale recipe that every class since tile starts fresh with
_FRESH_128 = ["--res", "128", "--channel-base", "2048", "--batch", "8", "--noise-per-channel"]
_FRESH_128_RF_EMA = _FRESH_128 + ["--bank-refresh", "256", "--ema-kimg", "10"]

#: name -> (how it starts, options). "fresh": a new run, created with the options. "state": resumed from a
#: compact state (``--from-state FILE``, default the class's committed state) with the options as recipe
#: changes (``tilegen train --resume`` accepts the loss weights, the learning rate, the bank refresh rate and
#: the EMA half-life; options.json records them).
CONFIGS = {
    "state_cb1024_128": ("state", []),
    # the 16-channel recipe continued from one of its own states at a quarter of the learning rate
    "cb2048_res128_lr5e4": ("state", ["--lr", "0.0005"]),
    # ... or at four times the R1 weight (0.0002 * 128^2 / 8 = 0.41 -> 1.64), the discriminator held smoother
    "cb2048_res128_g1.6": ("state", ["--r1-gamma", "1.6384"]),
    # ... or with one noise strength per feature channel (each layer's strength copied to its channels)
    "cb2048_res128_nc": ("state", ["--noise-per-channel"]),
    # ... or at a quarter of the R1 weight (0.41 -> 0.10): a discriminator allowed to see low-amplitude pixel noise
    "cb2048_res128_nc_g0.1": ("state", ["--r1-gamma", "0.1024"]),
    # ... or with 256 of the 2048 training items replaced by fresh procedural ones per kimg (each item is then
    # seen about 4 times instead of ~60 times by 120 kimg: the discriminator cannot learn the bank)
    "cb2048_res128_nc_rf256": ("state", ["--bank-refresh", "256"]),
    # ... and with a 10-kimg half-life for the generator's moving average (4x the default 2.5 at batch 8): only
    # G_ema changes, the average over a longer stretch of training
    "cb2048_res128_nc_rf256_ema10": ("state", ["--bank-refresh", "256", "--ema-kimg", "10"]),
    # ... continued with D's minibatch-stddev group over the whole batch of 8 instead of groups of 4: D sees the
    # spread of twice as many samples at once, so a kind the generator no longer draws weighs more in it
    "cb2048_res128_nc_rf256_ema10_mb8": ("state", ["--mbstd-group", "8"]),
    # ... and with L_repeat at weight 1 (every 8 iterations, half a batch drawn at twice the training size): the
    # samples' layout repeating 2x2 at capture sizes, which a discriminator at 128^2 cannot see, is penalised
    "cb2048_res128_nc_rf256_ema10_mb8_rep1": ("state", ["--repeat-weight", "1"]),
    # ... continued at a quarter of that weight once the repeat is below the data's and KID rises
    "cb2048_res128_nc_rf256_ema10_mb8_rep025": ("state", ["--repeat-weight", "0.25"]),
    "cb2048_res128": ("fresh", ["--res", "128", "--channel-base", "2048", "--batch", "8"]),
    # the recipe of the first model through the gate (tile, 68 kimg), started fresh for the next class
    "cb2048_res128_nc_fresh": ("fresh", _FRESH_128),
    # ... with the stone run's later additions from the start: bank refresh 256 per kimg and a 10-kimg G_ema half-life
    "cb2048_res128_nc_rf256_ema10_fresh": ("fresh", _FRESH_128_RF_EMA),
    # ... and with the matching-aware D term from the start (real maps paired with another item's pattern count
    # as fake), which made the 64² leather model follow its creases
    "cb2048_res128_nc_rf256_ema10_mm1_fresh": ("fresh", _FRESH_128_RF_EMA + ["--mismatch-weight", "1"]),
    # 64² crops of the same feature size in pixels as the 128² capture-scale data (tile: feature scale 3)
    "cb1024_res64": ("fresh", ["--res", "64", "--feature-scale", "3", "--channel-base", "1024", "--batch", "16"]),
    "cb2048_res64": ("fresh", ["--res", "64", "--feature-scale", "3", "--channel-base", "2048", "--batch", "16"]),
    "cb4096_res64": ("fresh", ["--res", "64", "--feature-scale", "3", "--channel-base", "4096", "--batch", "16"]),
    "cb1024_res128_b16_r32": ("fresh", ["--res", "128", "--channel-base", "1024", "--batch", "16",
                                         "--r1-every", "32"]),
}


def tilegen() -> list[str]:
    return [sys.executable, "-m", "tilegen_mi"]


#: Set by SIGTERM/SIGINT: the running segment is asked to stop (it checkpoints), no new one starts.
_STOP = {"flag": False, "child": None}


def _on_stop(signum, frame) -> None:
    _STOP["flag"] = True
    child = _STOP["child"]
    if child is not None and child.poll() is None:
        child.send_signal(signal.SIGTERM)  # `tilegen train` writes a checkpoint and exits


def run_segment(cmd: list[str], log: Path) -> tuple[int, float]:
    """Run ``cmd`` (niced) and return (exit code, CPU seconds of the process tree)."""
    with open(log, "a") as f:
        p = subprocess.Popen(["nice", "-n", "10"] + cmd, stdout=f, stderr=subprocess.STDOUT)
        _STOP["child"] = p
        if _STOP["flag"]:  # the signal came while the process was being started
            p.send_signal(signal.SIGTERM)
        _, status, usage = os.wait4(p.pid, 0)
        _STOP["child"] = None
    return os.waitstatus_to_exitcode(status), usage.ru_utime + usage.ru_stime


def kid_of(cls: str, model: Path, eval_res: int, n_kid: int, threads: int) -> dict:
    """``eval_generator.py --kid-only`` of ``model`` (unconditional classes: with ``--repetition``, how much
    its samples drawn larger repeat their training-size layout)."""
    from tilegen_mi.classes import get_class

    extra = [] if get_class(cls).conditional else ["--repetition"]
    out = subprocess.run(["nice", "-n", "10", sys.executable, str(ROOT / "scripts" / "eval_generator.py"),
                          "--class", cls, "--model", str(model), "--res", str(eval_res), "--capture-scale",
                          "--kid-only", "--n-kid", str(n_kid), "--threads", str(threads), "--json", *extra],
                         capture_output=True, text=True)
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}"}
    return json.loads(out.stdout)[cls]


def kimg_of(run: Path) -> float | None:
    log = run / "stats.jsonl"
    if not log.is_file():
        return None
    lines = [ln for ln in log.read_text().splitlines() if ln.strip()]
    for ln in reversed(lines):
        try:
            d = json.loads(ln)
        except json.JSONDecodeError:
            continue
        if "kimg" in d:
            return float(d["kimg"])
    return None


def _point(name: str, args, out: Path, snap: Path, cpu: float, wall, kimg) -> dict:
    """One point of a configuration's curve: the KID of snapshot ``snap`` after ``cpu`` training CPU-seconds."""
    if kimg is None:
        try:
            kimg = round(float(json.loads(snap.with_suffix(".json").read_text()).get("kimg")), 3)
        except (OSError, ValueError, TypeError):
            kimg = None
    k = kid_of(args.cls, snap, args.eval_res, args.n_kid, args.threads)
    point = {"config": name, "cpu_seconds": round(cpu, 1), "cpu_hours": round(cpu / 3600, 4),
             "wall_seconds_segment": wall, "kimg": kimg,
             "kid_filterbank": k.get("kid_filterbank"), "kid_mapstats": k.get("kid_mapstats"),
             "kid_filterbank_floor": k.get("kid_filterbank_floor"),
             "kid_mapstats_floor": k.get("kid_mapstats_floor"), "snapshot": str(snap.relative_to(out))}
    if "kinds" in k:  # classes with procedural kinds: which kinds the samples fall into
        point["kinds_samples"] = k["kinds"]["samples"]
        point["kinds_total_variation"] = k["kinds"]["total_variation"]
        point["kinds_recall"] = k["kinds"].get("recall")
    if "repetition" in k:  # unconditional classes: the 2x2 repeat of samples drawn larger, against the data's
        point["repetition"] = k["repetition"]["samples"]
        point["repetition_data"] = k["repetition"]["data"]
    if "error" in k:
        point["eval_error"] = k["error"]
    return point


def pilot_config(name: str, args, out: Path) -> list[dict]:
    start, create = CONFIGS[name]
    run = out / name
    snaps = out / f"{name}.snapshots"  # beside the run folder: `tilegen train` wants its own folder
    snaps.mkdir(parents=True, exist_ok=True)
    curve_file = snaps / "curve.json"
    curve = json.loads(curve_file.read_text()) if curve_file.is_file() else []
    cpu = curve[-1]["cpu_seconds"] if curve else 0.0
    # a snapshot kept by a segment whose evaluation was interrupted (the pilot was stopped): evaluate it now
    for snap in sorted(snaps.glob("cpu*.safetensors")):
        used = float(snap.stem[3:])
        if used > cpu + 1 and not any(p["snapshot"] == str(snap.relative_to(out)) for p in curve):
            curve.append(_point(name, args, out, snap, used, None, None))
            curve_file.write_text(json.dumps(curve, indent=1))
            print(json.dumps(curve[-1]), flush=True)
            cpu = used
    budget = args.budget * 60
    common = ["--threads", str(args.threads), "--precision", args.precision, "--minutes", str(args.segment),
              "--snap-min", str(args.segment), "--kimg", "100000"]
    while cpu < budget and not _STOP["flag"]:
        has_run = (run / "checkpoint.safetensors").is_file()
        cmd = tilegen() + ["train", args.cls, "--procedural", "--out", str(run)] + common
        if start == "state":
            cmd += ["--resume"] + create
            if not has_run and args.from_state:
                cmd += ["--from-state", str(args.from_state)]
        elif has_run:
            cmd.append("--resume")
        elif args.from_state:  # a fresh configuration continued elsewhere from its compact state
            cmd += ["--resume", "--from-state", str(args.from_state)]
        else:
            cmd += create
        t0 = time.time()
        code, used = run_segment(cmd, snaps / "train.log")
        if code != 0:
            raise SystemExit(f"{name}: training exited {code}; see {snaps / 'train.log'}")
        cpu += used
        snap = snaps / f"cpu{int(cpu):06d}.safetensors"
        shutil.copy2(run / "G_ema.safetensors", snap)
        for side in (run / "G_ema.json",):
            if side.is_file():
                shutil.copy2(side, snap.with_suffix(".json"))
        curve.append(_point(name, args, out, snap, cpu, round(time.time() - t0, 1), kimg_of(run)))
        curve_file.write_text(json.dumps(curve, indent=1))
        print(json.dumps(curve[-1]), flush=True)
    return curve


def plot(curves: dict, path: Path, cls: str, refs: dict | None = None, labels: dict | None = None) -> None:
    """KID against training CPU-hours per configuration (each point's own); ``refs`` ``{label: {key: value}}``
    draws reference lines (e.g. the shipped model), ``labels`` renames configurations in the legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # a curve continued under another configuration (a recipe change on resume) draws each part as its own line
    parts = {}
    for name, pts in curves.items():
        for p in pts:
            parts.setdefault(p.get("config", name), []).append(p)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key in zip(axes, ("kid_filterbank", "kid_mapstats")):
        for name, pts in parts.items():
            pts = [p for p in pts if p.get(key) is not None]
            if pts:
                ax.plot([p["cpu_hours"] for p in pts], [p[key] for p in pts], "o-",
                        label=(labels or {}).get(name, name))
        for j, (label, vals) in enumerate((refs or {}).items()):
            if vals.get(key) is not None:
                ax.axhline(vals[key], color=f"C{6 + j}", ls=":", label=label)
        floors = [p.get(key + "_floor") for pts in curves.values() for p in pts if p.get(key + "_floor") is not None]
        if floors:
            ax.axhline(sum(floors) / len(floors), color="grey", ls="--", label="procedural floor")
        ax.set_xlabel("training CPU-hours")
        ax.set_ylabel(key)
        ax.set_yscale("log")
        ax.set_title(f"{cls}: {key} (lower is better)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--class", dest="cls", default="tile")
    ap.add_argument("--out", required=True, help="pilot folder (one run folder per configuration)")
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, from {', '.join(CONFIGS)}")
    ap.add_argument("--from-state", type=Path, default=None,
                    help="compact state that 'state' configurations start from (default: the class's committed "
                         "state, tilegen_mi/weights/resume/CLASS.safetensors); a 'fresh' configuration without "
                         "its run folder continues from it instead of starting anew")
    ap.add_argument("--budget", type=float, default=40.0, help="training CPU-minutes per configuration")
    ap.add_argument("--segment", type=float, default=5.0, help="wall minutes per training segment")
    ap.add_argument("--precision", default="auto")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--eval-res", type=int, default=128)
    ap.add_argument("--n-kid", type=int, default=128)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.from_state is not None and not args.from_state.is_file():
        print(f"--from-state {args.from_state}: no such file; pass a compact state (tilegen train --export-state)",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = [c for c in args.configs.split(",") if c]
    unknown = [c for c in names if c not in CONFIGS]
    if unknown:
        print(f"unknown configuration {unknown[0]!r}: choose from {', '.join(CONFIGS)}", file=sys.stderr)
        return 2
    curves = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _on_stop)
    for name in names:
        if _STOP["flag"]:
            break
        curves[name] = pilot_config(name, args, out)
        (out / "pilot.json").write_text(json.dumps({"class": args.cls, "precision": args.precision,
                                                     "threads": args.threads, "budget_cpu_minutes": args.budget,
                                                     "curves": curves}, indent=1))
        try:
            plot(curves, out / "pilot.png", args.cls)
        except ImportError:  # matplotlib is optional: the curves are in pilot.json
            print("pilot: matplotlib not installed; no pilot.png (the curves are in pilot.json)", file=sys.stderr)
    if args.json:
        print(json.dumps(curves, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

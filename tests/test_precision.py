"""``precision="auto"``: bf16 only on hardware with native bf16 where it is measured faster, else fp32; the
choice is what doctor reports and what captures and training runs record."""
import json

import pytest

from tilegen_mi.errors import InputError
from tilegen_mi.system import cpu as cpumod
from tilegen_mi.system.cpu import CpuInfo, cpu_info, resolve_precision

AVX2 = CpuInfo(model="AMD EPYC", capability="AVX2", amx_bf16=False, avx512_bf16=False, cores=2)
AMX = CpuInfo(model="Intel Xeon", capability="AVX512", amx_bf16=True, avx512_bf16=True, cores=2)
AVX512BF16 = CpuInfo(model="AMD EPYC 9004", capability="AVX512", amx_bf16=False, avx512_bf16=True, cores=2)


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("TILEGEN_CACHE_DIR", str(tmp_path))
    return tmp_path


def test_auto_is_fp32_without_native_bf16(cache_dir, monkeypatch):
    calls = []
    monkeypatch.setattr(cpumod, "measure_bf16_speedup", lambda *a, **k: calls.append(1) or 5.0)
    c = resolve_precision("auto", info=AVX2)
    assert c.precision == "fp32" and "no native bf16" in c.reason
    assert not calls, "an emulating CPU is never benchmarked: bf16 cannot win there"


@pytest.mark.parametrize("info", [AMX, AVX512BF16])
@pytest.mark.parametrize("speedup,expected", [(1.6, "bf16"), (1.0, "fp32"), (0.4, "fp32")])
def test_auto_on_native_bf16_follows_the_measurement(cache_dir, monkeypatch, info, speedup, expected):
    monkeypatch.setattr(cpumod, "measure_bf16_speedup", lambda *a, **k: speedup)
    c = resolve_precision("auto", info=info, threads=2)
    assert c.precision == expected, c
    assert f"{speedup:.2f}x" in c.reason


def test_measurement_is_cached_per_machine(cache_dir, monkeypatch):
    calls = []
    monkeypatch.setattr(cpumod, "measure_bf16_speedup", lambda *a, **k: calls.append(1) or 1.5)
    first = resolve_precision("auto", info=AMX, threads=2)
    second = resolve_precision("auto", info=AMX, threads=2)
    assert len(calls) == 1 and first.precision == second.precision == "bf16"
    assert "cached" in second.reason and "cached" not in first.reason
    resolve_precision("auto", info=AMX, threads=1)  # another thread count is another measurement
    assert len(calls) == 2
    assert len(json.loads((cache_dir / "precision.json").read_text())) == 2


def test_unreadable_cache_is_measured_again(cache_dir, monkeypatch):
    (cache_dir / "precision.json").write_text("{not json")
    monkeypatch.setattr(cpumod, "measure_bf16_speedup", lambda *a, **k: 2.0)
    assert resolve_precision("auto", info=AMX, threads=2).precision == "bf16"


def test_explicit_choices_are_kept_with_a_notice_where_slow():
    slow = resolve_precision("bf16", info=AVX2)
    assert slow.precision == "bf16" and slow.notice and "emulated" in slow.notice
    assert resolve_precision("bf16", info=AMX).notice is None
    assert resolve_precision("fp32", info=AMX).precision == "fp32"


@pytest.mark.parametrize("bad", ["fp16", "BF16", "", None])
def test_unknown_precision_is_a_user_error(bad):
    with pytest.raises(InputError, match="precision"):
        resolve_precision(bad, info=AVX2)


def test_micro_benchmark_measures_a_ratio():
    r = cpumod.measure_bf16_speedup(threads=1, repeats=1)
    assert 0.01 < r < 100


def test_real_cpu_auto_matches_its_capability(cache_dir):
    info = cpu_info()
    c = resolve_precision("auto")
    if not info.native_bf16:
        assert c.precision == "fp32"
    assert info.model in info.kind


def test_doctor_reports_cpu_and_choice():
    from tilegen_mi.doctor import collect, format_report

    rep = collect(kernel=False)
    cpu = rep["cpu"]
    assert cpu["kind"] == cpu_info().kind
    assert cpu["precision_auto"]["precision"] in ("bf16", "fp32")
    if not cpu["native_bf16"]:
        assert cpu["precision_auto"]["precision"] == "fp32"
    text = format_report(rep)
    assert "CPU:" in text and f"precision: auto -> {cpu['precision_auto']['precision']}" in text


def test_defaults_are_auto():
    from tilegen_mi.capture import CaptureOptions
    from tilegen_mi.training.options import TrainingOptions

    assert CaptureOptions().precision == "auto"
    assert TrainingOptions().precision == "auto"
    with pytest.raises(InputError, match="precision"):
        CaptureOptions(precision="half").validate()


def test_resume_chooses_precision_for_this_machine(tmp_path):
    """A run folder recorded with bf16 (the old default) resumes with auto unless --precision is given."""
    from types import SimpleNamespace

    from tilegen_mi.training.options import COMMAND_LINE, TrainingOptions, resolve_options

    out = tmp_path / "run"
    out.mkdir()
    o = TrainingOptions.for_class("stone", procedural=True, precision="bf16")
    (out / "options.json").write_text(json.dumps(o.to_json()))
    args = SimpleNamespace(material_class="stone", out=str(out), resume=True, data=None, procedural=False,
                           **{k: None for k in COMMAND_LINE})
    assert resolve_options(args).precision == "auto"
    args.precision = "bf16"
    assert resolve_options(args).precision == "bf16"


def test_resume_does_not_inherit_a_time_box(tmp_path):
    """A state saved by a time-boxed run (--minutes 4) resumes without that limit unless --minutes is given."""
    from types import SimpleNamespace

    from tilegen_mi.training.options import COMMAND_LINE, TrainingOptions, resolve_options

    out = tmp_path / "run"
    out.mkdir()
    o = TrainingOptions.for_class("stone", procedural=True, minutes=4.0)
    (out / "options.json").write_text(json.dumps(o.to_json()))
    args = SimpleNamespace(material_class="stone", out=str(out), resume=True, data=None, procedural=False,
                           **{k: None for k in COMMAND_LINE})
    assert resolve_options(args).minutes is None
    args.minutes = 10.0
    assert resolve_options(args).minutes == 10.0


@pytest.mark.parametrize("given", [None, "ACTIVE"])
def test_openmp_wait_policy_default_is_set_before_torch(given):
    """Importing the package puts OMP_WAIT_POLICY=PASSIVE into the environment before torch loads (idle
    OpenMP threads sleep instead of spinning on cores other processes need); a user's own value wins."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if given:
        env["OMP_WAIT_POLICY"] = given
    code = ("import os, tilegen_mi, torch; from tilegen_mi.system.threads import openmp_settings; "
            "s = openmp_settings(); print(s['OMP_WAIT_POLICY'], s['set_before_torch'])")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == [given or "PASSIVE", "True"]

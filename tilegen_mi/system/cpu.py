"""The processor and the arithmetic precision chosen for it.

:func:`cpu_info` describes the CPU (model name, torch's vector capability, native bfloat16 units).
:func:`resolve_precision` turns a requested precision — ``"auto"`` (the default of every command that has a
choice), ``"bf16"`` or ``"fp32"`` — into the one a run uses, with the reason:

* on a CUDA device: bf16 where the GPU supports it natively, else fp32;
* on a CPU without native bf16 (no AMX-BF16 and no AVX512-BF16, e.g. every AVX2-only CPU): fp32. bfloat16
  is emulated there, measured 11x slower than fp32 for capture and training;
* on a CPU with native bf16: a one-time micro-benchmark of a forward + backward pass through a small stack
  of circular 3x3 convolutions at 128² (the shape of the generators' work) in both precisions; bf16 only when
  it is measured at least 5 % faster. The result is cached per CPU, thread count and torch version in
  ``$TILEGEN_CACHE_DIR`` (default ``~/.cache/tilegen_mi``) ``/precision.json``.

An explicit ``"bf16"`` on a CPU that only emulates it is accepted (the user asked), with a notice.
Numerics that need float32 stay float32 whatever is chosen (R1, demodulation, losses, the final maps).
"""
from __future__ import annotations

import functools
import json
import os
import platform
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import InputError

#: what a user may ask for
PRECISIONS = ("auto", "bf16", "fp32")
#: bf16 must be at least this much faster than fp32 in the micro-benchmark to be chosen
BF16_MIN_SPEEDUP = 1.05

__all__ = ["PRECISIONS", "CpuInfo", "PrecisionChoice", "cpu_info", "resolve_precision", "check_precision",
           "precision_cache_file", "measure_bf16_speedup"]


@dataclass(frozen=True)
class CpuInfo:
    """What the precision choice depends on."""

    model: str          # e.g. "AMD EPYC 7B13" or "Intel(R) Xeon(R) Platinum 8481C"
    capability: str     # torch's ATen CPU capability: "DEFAULT", "AVX2", "AVX512", ...
    amx_bf16: bool      # Intel AMX tiles (bf16 matrix units)
    avx512_bf16: bool   # AVX512-BF16 instructions
    cores: int          # CPUs this process may run on

    @property
    def native_bf16(self) -> bool:
        return self.amx_bf16 or self.avx512_bf16

    @property
    def kind(self) -> str:
        """One line: model, vector capability and bf16 units, e.g. ``AMD EPYC (AVX2, no native bf16)``."""
        units = [n for n, on in (("AMX-BF16", self.amx_bf16), ("AVX512-BF16", self.avx512_bf16)) if on]
        bf = ", ".join(units) if units else "no native bf16"
        return f"{self.model} ({self.capability}, {bf}, {self.cores} cores)"

    def to_json(self) -> dict:
        return {**asdict(self), "native_bf16": self.native_bf16, "kind": self.kind}


@dataclass(frozen=True)
class PrecisionChoice:
    """A resolved precision: what was asked, what is used, and why."""

    requested: str
    precision: str      # "bf16" or "fp32"
    reason: str
    device: str = "cpu"

    @property
    def notice(self) -> str | None:
        """A line for the user when the choice is an explicit request the hardware runs slowly, else None."""
        return f"--precision bf16: {self.reason.split('note: ', 1)[1]}" if "note: " in self.reason else None

    def to_json(self) -> dict:
        return asdict(self)


def _model_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return " ".join(line.split(":", 1)[1].split())
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


@functools.lru_cache(maxsize=1)
def cpu_info() -> CpuInfo:
    """The CPU this process runs on (cached)."""
    import torch

    def probe(name):
        fn = getattr(torch.cpu, name, None)
        try:
            return bool(fn()) if fn is not None else False
        except Exception:  # an old or unusual torch build: no claim of native support
            return False

    try:
        cap = str(torch.backends.cpu.get_cpu_capability())
    except Exception:
        cap = "unknown"
    return CpuInfo(model=_model_name(), capability=cap, amx_bf16=probe("_is_amx_tile_supported"),
                   avx512_bf16=probe("_is_avx512_bf16_supported"), cores=_cores())


def check_precision(value: str, what: str = "--precision") -> str:
    """``value`` if it is one of :data:`PRECISIONS`, else an :class:`InputError` naming it."""
    if value not in PRECISIONS:
        raise InputError(f"{what} must be one of {', '.join(PRECISIONS)} (auto picks the faster for this "
                         f"machine), got {value!r}")
    return value


def precision_cache_file() -> Path:
    base = os.environ.get("TILEGEN_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "tilegen_mi")
    return Path(base) / "precision.json"


def measure_bf16_speedup(threads: int | None = None, repeats: int = 5) -> float:
    """fp32 time / bf16 time of a forward + backward pass through four circular 3x3 convolutions
    (16 -> 32 -> 32 -> 16 -> 5 channels, batch 4, 128²), best of ``repeats`` after a warm-up."""
    import torch
    import torch.nn.functional as F

    g = torch.Generator().manual_seed(0)
    chans = [16, 32, 32, 16, 5]
    ws = [torch.randn(o, i, 3, 3, generator=g) * 0.1 for i, o in zip(chans[:-1], chans[1:])]
    x0 = torch.randn(4, chans[0], 128, 128, generator=g)
    old = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)

    def step(bf16: bool) -> float:
        w = [t.clone().requires_grad_(True) for t in ws]
        t0 = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            x = x0
            for k in w:
                x = F.leaky_relu(F.conv2d(F.pad(x, (1, 1, 1, 1), mode="circular"), k), 0.2)
        x.float().square().mean().backward()
        return time.perf_counter() - t0

    try:
        times = {}
        for bf16 in (False, True):
            step(bf16)
            times[bf16] = min(step(bf16) for _ in range(repeats))
    finally:
        torch.set_num_threads(old)
    return times[False] / max(times[True], 1e-9)


def _cached_speedup(info: CpuInfo, threads: int) -> tuple[float, bool]:
    """(speed-up, whether it came from the cache); measured once per CPU, threads and torch version."""
    import torch

    key = f"{info.model}|{info.capability}|amx={info.amx_bf16}|avx512bf16={info.avx512_bf16}|" \
          f"threads={threads}|torch={torch.__version__}"
    path = precision_cache_file()
    try:
        cache = json.loads(path.read_text())
        if isinstance(cache, dict) and isinstance(cache.get(key), (int, float)):
            return float(cache[key]), True
    except (OSError, ValueError):
        cache = {}
    if not isinstance(cache, dict):
        cache = {}
    speedup = measure_bf16_speedup(threads)
    cache[key] = round(speedup, 4)
    try:  # a cache we cannot write only costs the next run another ~2 s measurement
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(cache, indent=1))
        os.replace(tmp, path)
    except OSError:
        pass
    return speedup, False


def resolve_precision(requested: str = "auto", device: str = "cpu", threads: int | None = None,
                      info: CpuInfo | None = None) -> PrecisionChoice:
    """The precision a run uses for ``requested`` on ``device`` (``"cpu"`` or a CUDA device string).

    Raises:
        InputError: ``requested`` is not one of :data:`PRECISIONS`.
    """
    import torch

    check_precision(requested)
    dev = str(device)
    if dev.startswith("cuda"):
        native = bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
        if requested != "auto":
            return PrecisionChoice(requested, requested, "requested", dev)
        return PrecisionChoice(requested, "bf16" if native else "fp32",
                               "the GPU has native bf16" if native else "the GPU has no native bf16", dev)
    info = info or cpu_info()
    if requested == "fp32":
        return PrecisionChoice(requested, "fp32", "requested", dev)
    if requested == "bf16":
        why = "requested" if info.native_bf16 else (
            f"requested; note: {info.model} has no native bf16 (no AMX-BF16 or AVX512-BF16), so bf16 is "
            f"emulated and typically about 10x slower than fp32 here (--precision auto picks fp32)")
        return PrecisionChoice(requested, "bf16", why, dev)
    if not info.native_bf16:
        return PrecisionChoice(requested, "fp32", f"{info.model} ({info.capability}) has no native bf16 "
                               f"(no AMX-BF16 or AVX512-BF16): bf16 would be emulated, about 10x slower", dev)
    n = threads or torch.get_num_threads()
    speedup, cached = _cached_speedup(info, n)
    src = "cached measurement" if cached else "measured"
    if speedup >= BF16_MIN_SPEEDUP:
        return PrecisionChoice(requested, "bf16", f"native bf16, {src} {speedup:.2f}x faster than fp32 "
                               f"({n} threads)", dev)
    return PrecisionChoice(requested, "fp32", f"native bf16 but {src} only {speedup:.2f}x fp32's speed "
                           f"({n} threads; bf16 needs >= {BF16_MIN_SPEEDUP:.2f}x)", dev)

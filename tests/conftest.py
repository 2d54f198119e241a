import os
from pathlib import Path

import pytest
import torch

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
PHOTOS = SHARED / "data" / "photos"


@pytest.fixture(scope="session")
def mi():
    """Mitsuba with the llvm_ad_rgb variant (the CPU variant the tests run on), set up once per session."""
    from tilegen_mi.backend import mitsuba

    return mitsuba("llvm_ad_rgb")


@pytest.fixture(autouse=True)
def drjit_cleanup(request):
    """After a test that uses ``mi`` (directly or through another fixture), clean up as Mitsuba's own test
    suite does: wait for running kernels, drop the compiled kernels, the kernel history and the cached
    allocations, and restore the default Dr.Jit flags, so memory does not grow from test to test."""
    yield
    if "mi" not in request.fixturenames:
        return
    import drjit as dr

    dr.sync_thread()
    dr.flush_kernel_cache()
    dr.kernel_history_clear()
    dr.flush_malloc_cache()
    dr.set_flag(dr.JitFlag.Default, True)


@pytest.fixture(scope="session")
def photos_dir():
    if not (PHOTOS / "manifest.json").exists():
        pytest.skip("../shared/data/photos is not present")
    return PHOTOS


@pytest.fixture
def rng():
    return torch.Generator().manual_seed(0)

import os
import sys
from pathlib import Path

import pytest
import torch

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
PHOTOS = SHARED / "data" / "photos"


# ------------------------------------------------------------------------------------------------
# Mitsuba variants, requested explicitly (the way Mitsuba 3's own tests/conftest.py does it)
# ------------------------------------------------------------------------------------------------
#: Fixtures that set a Mitsuba variant for the test that requests them (directly or through another
#: function-scoped fixture). A test that sets or changes the variant must request one (see the guard below).
VARIANT_FIXTURES = ("mi", "variant_llvm_ad_rgb", "variant_scalar_rgb")


def _set_variant(variant: str):
    """``mitsuba`` with ``variant`` active, through the project's backend (so its LLVM discovery runs before
    Dr.Jit is imported and its plugin hooks run after a switch). Setting the variant that is already active
    reloads nothing: the backend compares ``mi.variant()`` first, and its LLVM lookup is done once."""
    try:
        from tilegen_mi.system.backend import mitsuba
    except ImportError:  # before the move to tilegen_mi/system/
        from tilegen_mi.backend import mitsuba
    return mitsuba(variant)


def _variant_fixture(variant: str):
    def fixture():
        return _set_variant(variant)

    fixture.__name__ = f"variant_{variant}"
    fixture.__doc__ = f"Set the Mitsuba variant {variant!r} for this test; returns the ``mitsuba`` module."
    return pytest.fixture(fixture, name=f"variant_{variant}")


variant_llvm_ad_rgb = _variant_fixture("llvm_ad_rgb")   # the variant the project's tests run on
variant_scalar_rgb = _variant_fixture("scalar_rgb")


@pytest.fixture
def mi(variant_llvm_ad_rgb):
    """The ``mitsuba`` module with llvm_ad_rgb set for this test (an alias of ``variant_llvm_ad_rgb``)."""
    return variant_llvm_ad_rgb


@pytest.fixture(scope="module")
def mi_module():
    """``mitsuba`` with llvm_ad_rgb, set when a *module*-scoped fixture that needs it is built (function-scoped
    ``mi`` cannot be requested there). It does not count as a variant request: the tests that use such a
    fixture request ``mi`` themselves."""
    return _set_variant("llvm_ad_rgb")


def _active_variant():
    """``mitsuba.variant()``, or None while mitsuba is not imported (never imports it)."""
    mod = sys.modules.get("mitsuba")
    return None if mod is None else mod.variant()


def _requested_variant(item) -> bool:
    return any(f in VARIANT_FIXTURES for f in getattr(item, "fixturenames", ()))


def _variant_guard_message(item, before, after) -> str:
    what = (f"first set the Mitsuba variant to {after!r}" if before is None
            else f"changed the Mitsuba variant from {before!r} to {after!r}")
    return (f"{item.nodeid} {what} without requesting a variant fixture, so the variant it runs on depends on "
            f"test order. Request the fixture `mi` (or `variant_llvm_ad_rgb`; `variant_scalar_rgb` for the "
            f"scalar variant) in the test's signature or with @pytest.mark.usefixtures(\"mi\").")


_VARIANT_BEFORE = pytest.StashKey()


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    # read before any fixture of this test is set up (module-scoped ones included)
    item.stash[_VARIANT_BEFORE] = _active_variant()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    result = yield
    if "mitsuba_variant_guard" in getattr(item, "fixturenames", ()) and not _requested_variant(item):
        before, after = item.stash.get(_VARIANT_BEFORE, None), _active_variant()
        if after != before:
            pytest.fail(_variant_guard_message(item, before, after), pytrace=False)
    return result


@pytest.fixture(autouse=True)
def mitsuba_variant_guard():
    """Fail a test that sets or changes the Mitsuba variant (in its fixtures or its body) without requesting a
    variant fixture (``VARIANT_FIXTURES``). The variant is read before the test's first fixture is set up and
    again after its body ran; the comparison runs in ``pytest_runtest_call``, so the test is reported FAILED
    (not as a teardown error). A module may override this fixture to opt out."""
    yield


@pytest.fixture(autouse=True)
def drjit_cleanup(request):
    """After a test that uses a variant fixture (``mi``, ``variant_*``, ``mi_module``), clean up as Mitsuba's
    own test suite does: wait for running kernels, drop the compiled kernels, the kernel history and the cached
    allocations, and restore the default Dr.Jit flags, so memory does not grow from test to test."""
    yield
    if not any(f in VARIANT_FIXTURES or f == "mi_module" for f in request.fixturenames):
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


@pytest.fixture(scope="session")
def tiny_stone_generator(tmp_path_factory):
    """A tiny unconditional stone generator file (32 px; a capture with it takes about a second on a CPU)."""
    from tilegen_mi.nets import GeneratorConfig, TileGenerator, save_generator

    torch.manual_seed(0)
    cfg = GeneratorConfig(res=32, start_res=8, enc_bottom=4, z_dim=16, w_dim=16, map_layers=2, channel_base=256,
                          channel_max=16, spatial_latent=4, conditional=False, out_channels=5,
                          material_class="stone", height_scale=0.6)
    path = tmp_path_factory.mktemp("tiny_generator") / "stone_tiny.safetensors"
    save_generator(path, TileGenerator(cfg).eval(), {"kimg": 0})
    return path

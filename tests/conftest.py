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
    """Mitsuba with the llvm_ad_rgb variant (the CPU variant the tests run on)."""
    from tilegen_mi.backend import mitsuba

    return mitsuba("llvm_ad_rgb")


@pytest.fixture(scope="session")
def photos_dir():
    if not (PHOTOS / "manifest.json").exists():
        pytest.skip("../shared/data/photos is not present")
    return PHOTOS


@pytest.fixture
def rng():
    return torch.Generator().manual_seed(0)

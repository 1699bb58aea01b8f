"""Shared test fixtures: locations of optional real data, and deterministic torch settings.

Real data is optional: ``../shared/data`` (the project's real drone footage, read in place, never
copied) and Debian's ``opencv-doc`` samples. Tests that need them skip when they are absent.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("COMET_SHARED", REPO.parent / "shared"))
SHARED_DATA = SHARED / "data"
PEER_MODELS = SHARED / "peers" / "models"
OPENCV_DATA = Path(os.environ.get("COMET_OPENCV_DATA", "/usr/share/doc/opencv-doc/examples/data"))

torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))


@pytest.fixture(scope="session", autouse=True)
def _private_onnx_cache(tmp_path_factory):
    """Keep the ONNX backbone cache of test runs out of the user's ~/.cache."""
    if "COMET_TRACKER_CACHE" not in os.environ:
        os.environ["COMET_TRACKER_CACHE"] = str(tmp_path_factory.mktemp("comet-cache"))
    yield


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data not available at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture
def peer_models() -> Path:
    if not (PEER_MODELS / "nanotrack_backbone_sim.onnx").is_file():
        pytest.skip(f"peer ONNX models not available at {PEER_MODELS}")
    return PEER_MODELS


@pytest.fixture
def opencv_data() -> Path:
    if not (OPENCV_DATA / "vtest.avi").is_file():
        pytest.skip(f"opencv-doc samples not available at {OPENCV_DATA} (apt-get install opencv-doc)")
    return OPENCV_DATA


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(scope="module")
def one_torch_thread():
    """Torch on one thread for a whole test module (``pytestmark = pytest.mark.usefixtures(...)``).

    Small-tensor workloads are bound by per-op overhead; a second OpenMP thread only adds
    synchronisation (and spin-waiting on a shared machine), so they run single-threaded.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def lite0():
    """The EfficientNet-Lite0 backbone with its bundled ImageNet weights (frozen, so shareable)."""
    from comet_tracker.models.backbones import build_backbone

    return build_backbone("efficientnet_lite0")

"""Shared test setup: headless rendering and the YCB assets from ../shared (or $CNVAE_YCB_ROOT)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
from synthetic_data import shared_world_model

os.environ.setdefault("MUJOCO_GL", "egl")
_SHARED_YCB = Path(__file__).resolve().parents[1].parent / "shared" / "assets" / "ycb_sim"
if "CNVAE_YCB_ROOT" not in os.environ and _SHARED_YCB.is_dir():
    os.environ["CNVAE_YCB_ROOT"] = str(_SHARED_YCB)


def ycb_available() -> bool:
    root = os.environ.get("CNVAE_YCB_ROOT")
    return bool(root) and Path(root, "meshes").is_dir()


needs_ycb = pytest.mark.skipif(not ycb_available(), reason="YCB assets not found: set CNVAE_YCB_ROOT")

# Small world models trained once per session on synthetic data (no simulator).

@pytest.fixture(scope="session")
def cnvae_path(tmp_path_factory):
    return shared_world_model(tmp_path_factory.getbasetemp(), model="cnvae")


@pytest.fixture(scope="session")
def nvae_path(tmp_path_factory):
    return shared_world_model(tmp_path_factory.getbasetemp(), model="nvae", epochs=4)

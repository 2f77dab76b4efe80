"""Shared fixtures: the real demonstrations in ../shared/data (next to the repository)."""

import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("CDMP_DATA", ROOT.parent / "shared" / "data"))


def robotasks_path(task: str) -> Path:
    p = DATA / "robotasks9" / f"{task}.npy"
    if not p.exists():
        raise FileNotFoundError(f"real demonstration {p} missing: the repository must sit next to "
                                "shared/ (or set CDMP_DATA)")
    return p


@pytest.fixture(scope="session")
def data_dir():
    return DATA


@pytest.fixture
def rng():
    return np.random.default_rng(12345)

"""Shared fixtures: the real demonstrations in ``$CDMP_DATA`` (:func:`cdmp.io.data_dir`)."""

from pathlib import Path

import numpy as np
import pytest

from cdmp.io import data_dir as _data_dir

ROOT = Path(__file__).resolve().parents[1]
DATA = _data_dir()


def robotasks_path(task: str) -> Path:
    p = DATA / "robotasks9" / f"{task}.npy"
    if not p.exists():
        raise FileNotFoundError(f"real demonstration {p} missing: set CDMP_DATA to the shared data folder")
    return p


@pytest.fixture(scope="session")
def data_dir():
    return DATA


@pytest.fixture
def rng():
    return np.random.default_rng(12345)

import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def hygipo_binary() -> str:
    return os.environ.get("HYGIPO_BINARY", str(ROOT / "build" / "hygipo"))


@pytest.fixture(scope="session")
def paper_config() -> str:
    return str(ROOT / "configs" / "paper_sim.json")

"""Shared fixtures of the Python tests."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def cli():
    """The release `deepavo` binary, built once."""
    subprocess.run(["cargo", "build", "--release", "--quiet", "--bin", "deepavo"], cwd=REPO, check=True)
    path = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")) / "release" / "deepavo"
    assert path.is_file(), path
    return str(path)


@pytest.fixture(scope="session")
def cli_env():
    return dict(os.environ, XDG_RUNTIME_DIR=os.environ.get("XDG_RUNTIME_DIR", "/tmp"))

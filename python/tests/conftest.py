"""Shared fixtures of the Python tests."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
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


@pytest.fixture(scope="session")
def deepavo(tmp_path_factory):
    """Builds the wheel, installs it into a temporary site folder and imports it."""
    maturin = [sys.executable, "-m", "maturin"]
    if subprocess.run(maturin + ["--version"], capture_output=True).returncode != 0:
        if shutil.which("maturin") is None:
            pytest.fail("maturin is not installed: python3 -m pip install maturin (.ci/run does)")
        maturin = ["maturin"]
    wheels = tmp_path_factory.mktemp("wheels")
    subprocess.run(
        maturin + ["build", "--release", "--quiet", "-m", str(REPO / "python/Cargo.toml"), "-o", str(wheels)],
        check=True,
    )
    (wheel,) = wheels.glob("deepavo-*.whl")
    site = tmp_path_factory.mktemp("site")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site), str(wheel)],
        check=True,
    )
    sys.path.insert(0, str(site))
    import deepavo as module

    assert Path(module.__file__).resolve().is_relative_to(site.resolve()), module.__file__
    return module

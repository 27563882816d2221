"""The built wheel installs into a fresh virtual environment and works with numpy alone."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import ROOT

pytestmark = pytest.mark.slow

SMOKE = """
import numpy as np, graspsel
from graspsel.examples import collar_example
s = collar_example((120, 160))
g = graspsel.select(s.mask, s.depth, camera=s.camera)
assert [x.side for x in g] == ["left", "right"], g
try:
    import torch  # noqa: F401
    raise SystemExit("torch should not be installed in this environment")
except ImportError:
    pass
print("ok", graspsel.__version__)
"""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    maturin = shutil.which("maturin", path=str(Path(sys.executable).parent))
    if maturin is None or shutil.which("cargo") is None:
        pytest.skip("building the wheel needs maturin and cargo")
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([maturin, "build", "--release", "--quiet", "-o", str(out)], cwd=ROOT,
                   check=True, timeout=900)
    (whl,) = out.glob("graspsel-*.whl")
    return whl


def test_wheel_ships_the_stub_and_marker(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    for needed in ("graspsel/_core.pyi", "graspsel/py.typed", "graspsel/__init__.py"):
        assert needed in names
    assert any(n.startswith("graspsel/_core") and n.endswith(".so") for n in names)


def test_wheel_works_in_a_fresh_venv_without_rust_or_torch(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", str(wheel)], check=True,
                   timeout=600)
    # No cargo or rustc on PATH: the wheel must not need a toolchain.
    env = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp")}
    run = subprocess.run([str(py), "-c", SMOKE], capture_output=True, text=True, env=env,
                         cwd=tmp_path, timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("ok")
    cli = venv / "bin" / "graspsel"
    help_run = subprocess.run([str(cli), "--help"], capture_output=True, text=True, env=env,
                              timeout=300)
    assert help_run.returncode == 0, help_run.stderr
    assert "select" in help_run.stdout
    # Commands that need the heavy extras say which one to install, without a traceback.
    for argv in (["demo", "--out", str(tmp_path / "demo")],
                 ["export", "--checkpoint", "c.pt", "--onnx", "m.onnx"],
                 ["synth", "--out", str(tmp_path / "synth"), "--count", "1"],
                 ["select", "--mask", "m.png", "--depth", "d.png"]):
        (tmp_path / "m.png").write_bytes(b"not read")
        (tmp_path / "d.png").write_bytes(b"not read")
        run = subprocess.run([str(cli), *argv], capture_output=True, text=True, env=env,
                             cwd=tmp_path, timeout=300)
        assert run.returncode == 2, (argv, run.stderr)
        assert "pip install 'graspsel[full]'" in run.stderr, (argv, run.stderr)
        assert "Traceback" not in run.stderr

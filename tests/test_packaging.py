"""The packaging claims hold: licence, version, Python versions, extras and dependency groups,
what `make demo` and `make test` install, and docs that stand on their own."""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import tomllib

from conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from requirements import requirements

PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]
CARGO = tomllib.loads((ROOT / "Cargo.toml").read_text())["package"]

# Distribution name -> the module it provides.
IMPORT_NAME = {"opencv-python-headless": "cv2", "pyyaml": "yaml", "pillow": "PIL"}


def _dist(req: str) -> str:
    return re.split(r"[<>=!~;\[ ]", req, maxsplit=1)[0].strip().lower()


def _module(req: str) -> str:
    dist = _dist(req)
    return IMPORT_NAME.get(dist, dist.replace("-", "_"))


def _imported_modules(folders: list[Path]) -> set[str]:
    """Top-level modules imported (or passed to graspsel's ``require``) by the Python files."""
    found: set[str] = set()
    for folder in folders:
        for path in folder.rglob("*.py"):
            tree = ast.parse(path.read_text(), str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    found |= {a.name.split(".")[0] for a in node.names}
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    found.add(node.module.split(".")[0])
                elif (isinstance(node, ast.Call) and getattr(node.func, "id", None) in
                      ("require", "import_module") and node.args and
                      isinstance(node.args[0], ast.Constant)):
                    found.add(str(node.args[0].value).split(".")[0])
    return found


def test_licence_is_mit_everywhere():
    assert PROJECT["license"] == "MIT" == CARGO["license"]
    assert PROJECT["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Permission is hereby granted, free of charge" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS"' in text
    assert not any(c.startswith("License ::") for c in PROJECT["classifiers"])
    # maturin writes PEP 639 metadata from 1.9 on.
    assert PYPROJECT["build-system"]["requires"] == ["maturin>=1.9,<2"]


def test_one_version_number_from_cargo():
    assert "version" not in PROJECT
    assert PROJECT["dynamic"] == ["version"]
    assert re.fullmatch(r"\d+\.\d+\.\d+", CARGO["version"])
    import graspsel

    assert graspsel.__version__ == CARGO["version"]


def test_python_classifiers_run_from_the_oldest_supported_version():
    oldest = int(re.fullmatch(r">=3\.(\d+)", PROJECT["requires-python"]).group(1))
    minors = sorted(int(c.rsplit(".", 1)[1]) for c in PROJECT["classifiers"]
                    if re.fullmatch(r"Programming Language :: Python :: 3\.\d+", c))
    assert minors == list(range(oldest, oldest + len(minors)))
    assert sys.version_info[1] in minors
    # abi3 from the oldest version: one wheel serves them all.
    assert f'"abi3-py3{oldest}"' in (ROOT / "Cargo.toml").read_text()
    assert PYPROJECT["tool"]["ruff"]["target-version"] == f"py3{oldest}"


def test_readme_python_claims_are_those_of_the_package_and_the_makefile():
    readme = (ROOT / "README.md").read_text()
    claims = set(re.findall(r"Python 3\.(\d+)\+", readme))
    oldest = re.fullmatch(r">=3\.(\d+)", PROJECT["requires-python"]).group(1)
    make_min = re.search(r"sys\.version_info < \(3, (\d+)\)",
                         (ROOT / "Makefile").read_text()).group(1)
    assert claims == {oldest, make_min}
    assert f"Python 3.{make_min}+ (the Makefile" in readme
    assert f"supports Python 3.{oldest}+" in readme


def test_dev_tools_are_a_dependency_group_not_an_extra():
    assert "dev" not in PROJECT["optional-dependencies"]
    dev = {_dist(r) for r in PYPROJECT["dependency-groups"]["dev"]}
    assert {"pytest", "hypothesis", "ruff", "mypy"} <= dev


def test_every_declared_dependency_is_imported_by_the_code():
    used = _imported_modules([ROOT / "python", *([ROOT / "training"] if (ROOT / "training")
                                                 .exists() else [])])
    declared = [*PROJECT["dependencies"], *(r for reqs in
                                            PROJECT["optional-dependencies"].values()
                                            for r in reqs)]
    unused = sorted({_dist(r) for r in declared if _module(r) not in used})
    assert unused == [], f"declared but never imported by python/: {unused}"
    test_side = _imported_modules([ROOT / "tests", ROOT / "benchmarks"])
    # Tools the Makefile runs, and what in it shows that it runs them.
    used_by_make = {"ruff": "ruff check", "mypy": "mypy.stubtest", "pytest-xdist": "pytest -q -n"}
    makefile = (ROOT / "Makefile").read_text()
    for req in PYPROJECT["dependency-groups"]["dev"]:
        dist = _dist(req)
        tool = dist in used_by_make and used_by_make[dist] in makefile
        assert tool or _module(req) in test_side, f"dev group: {dist} is never used"


def test_every_optional_import_names_an_extra_that_brings_it():
    from graspsel._optional import _EXTRA

    extras = PROJECT["optional-dependencies"]
    for module, extra in _EXTRA.items():
        assert any(_module(r) == module for r in extras[extra]), (module, extra)
    # And every third-party module the package imports is numpy or comes with an extra.
    stdlib = set(sys.stdlib_module_names)
    third = {m for m in _imported_modules([ROOT / "python"])
             if m not in stdlib and m not in ("graspsel", "__future__")}
    provided = {_module(r) for reqs in extras.values() for r in reqs} | {"numpy"}
    assert third <= provided, sorted(third - provided)
    # Reading PNG masks needs no extra at all; OpenCV alone is the io extra.
    assert [_dist(r) for r in extras["io"]] == ["opencv-python-headless"]


def test_requirements_script_lists_what_the_makefile_installs():
    full = requirements(["full"])
    assert full[0].startswith("numpy")
    assert set(full[1:]) == set(PROJECT["optional-dependencies"]["full"])
    everything = requirements([], all_extras=True)
    for extra in PROJECT["optional-dependencies"].values():
        assert set(extra) <= set(everything)
    assert len(everything) == len(set(everything))
    with pytest.raises(KeyError, match="no extra nope"):
        requirements(["nope"])


@pytest.fixture(scope="module")
def make_plans():
    if shutil.which("make") is None:
        pytest.skip("make is not installed")

    def plan(target):
        # -n: print, never run; -B: as on a fresh clone, every step out of date.
        return subprocess.run(["make", "-n", "-B", target], cwd=ROOT, capture_output=True,
                              text=True, check=True, timeout=60).stdout

    return {t: plan(t) for t in ("demo", "test")}


def test_make_demo_installs_only_what_the_demo_needs(make_plans):
    demo = make_plans["demo"]
    assert "tools/requirements.py full > .venv/requirements-demo.txt" in demo
    assert "--group dev" not in demo and "--all" not in demo
    assert "onnx" not in demo
    assert "graspsel demo" in demo
    test = make_plans["test"]
    assert "tools/requirements.py --all > .venv/requirements-test.txt" in test
    assert "-r .venv/requirements-test.txt --group dev" in test
    for step in ("cargo fmt --check", "cargo nextest run", "mypy.stubtest", "pytest"):
        assert step in test
    # The nextest check comes first and says how to get it.
    assert test.index("cargo nextest --version") < test.index("cargo fmt --check")
    assert "cargo install cargo-nextest --locked" in test
    assert "cargo install cargo-nextest --locked" in (ROOT / "README.md").read_text()
    assert (ROOT / ".ci" / "run").read_text().strip().endswith("make test")


def test_the_demo_imports_nothing_make_demo_does_not_install(tmp_path):
    pytest.importorskip("torch")
    script = (
        "import sys\n"
        "from graspsel.cli import main\n"
        f"rc = main(['demo', '--out', {str(tmp_path)!r}, '--size', '64', '80', '--no-trial'])\n"
        "print(sorted({m.split('.')[0] for m in sys.modules}))\n"
        "sys.exit(rc)\n")
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         cwd=tmp_path, timeout=300)
    assert run.returncode == 0, run.stderr
    loaded = set(ast.literal_eval(run.stdout.strip().splitlines()[-1]))
    demo = {_module(r) for r in requirements(["full"])}
    others = {_module(r) for r in requirements([], all_extras=True)} - demo
    assert not loaded & others, f"the demo imports {sorted(loaded & others)}, outside make demo"


def test_long_description_and_docstrings_stand_on_their_own():
    readme = (ROOT / "README.md").read_text()
    assert "../shared" not in readme
    assert "docs/method.md" in readme and (ROOT / "docs" / "method.md").exists()
    outside = [str(p.relative_to(ROOT)) for p in (ROOT / "python").rglob("*.py*")
               if "../shared" in p.read_text(errors="replace")]
    assert outside == []
    method = (ROOT / "docs" / "method.md").read_text()
    for n in range(1, 8):
        assert f"\n## {n}. " in method

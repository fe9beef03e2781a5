"""The install (issue 17, item 4): every package mrest imports is declared in pyproject.toml,
and a fresh virtual environment built from pyproject.toml alone imports every module of the
package.

The fresh environment is built as the README says: ``python -m venv``, then torch first
(``$TORCH_SPEC``, default ``torch==2.13.0`` as ``scripts/setup.sh``, so that pip takes the
build this machine has rather than whatever a range would pick), then mrest from a copy of
``pyproject.toml``, ``README.md`` and ``src/`` only: nothing else in the working tree helps.
"""

from __future__ import annotations

import ast
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "mrest"

NOT_INSTALLED_HERE = {"rerun": "rerun-sdk", "ray": "ray"}
"""Import name -> distribution, for optional packages the test environment may lack (where
installed, the installed metadata decides)."""


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def declared() -> dict[str, str]:
    """Normalised distribution name -> where pyproject.toml declares it."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    out: dict[str, str] = {}
    for extra, reqs in [("dependencies", project["dependencies"]),
                        *project.get("optional-dependencies", {}).items()]:
        for req in reqs:
            name = re.match(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)", req).group(1)
            out.setdefault(_norm(name), extra)
    return out


def imported_packages() -> dict[str, set[str]]:
    """Top-level third-party module -> the package files importing it (anywhere in them)."""
    out: dict[str, set[str]] = {}
    for f in SRC.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for n in names:
                top = n.split(".")[0]
                if top != "mrest" and top not in sys.stdlib_module_names:
                    out.setdefault(top, set()).add(str(f.relative_to(ROOT)))
    return out


def test_every_imported_package_is_declared():
    decl = declared()
    dists = importlib.metadata.packages_distributions()
    undeclared = []
    for module, files in sorted(imported_packages().items()):
        names = dists.get(module) or [NOT_INSTALLED_HERE.get(module, module)]
        if not any(_norm(d) in decl for d in names):
            undeclared.append(f"{module} (distribution {names}) imported by {sorted(files)}")
    assert not undeclared, "imported but not declared in pyproject.toml: " + "; ".join(undeclared)


IMPORT_ALL = r"""
import importlib, json, pkgutil, sys
import mrest
errors = {}
names = [m.name for m in pkgutil.walk_packages(mrest.__path__, "mrest.",
                                               onerror=lambda n: errors.setdefault(n, "walk"))]
for n in names:
    if n.split(".")[-1] == "__main__":
        continue  # runs the CLI; checked with `python -m mrest --help` instead
    try:
        importlib.import_module(n)
    except Exception as e:
        errors[n] = f"{type(e).__name__}: {e}"
from mrest.models.vlm.mini import PACKAGED_DIR
print(json.dumps({"file": mrest.__file__, "modules": names, "errors": errors,
                  "mini_weights": sorted(p.name for p in PACKAGED_DIR.iterdir())}))
"""


def _source_modules() -> set[str]:
    out = set()
    for f in SRC.rglob("*.py"):
        parts = f.relative_to(SRC.parent).with_suffix("").parts
        out.add(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return out - {"mrest"}


def _run(cmd: list[str], timeout: float, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_every_module_imports_in_a_fresh_environment(tmp_path):
    project = tmp_path / "project"  # pyproject.toml, README.md and src/ only
    project.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, project / name)
    shutil.copytree(ROOT / "src", project / "src",
                    ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc"))
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], 120).check_returncode()
    py = str(venv / "bin" / "python")
    env = {**os.environ, "PIP_NO_INPUT": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    env.pop("PYTHONPATH", None)
    probe = _run([py, "-m", "pip", "index", "versions", "zarr"], 180, env=env)
    if probe.returncode != 0:
        pytest.skip("the package index is unreachable from here (`pip index versions zarr` "
                    f"failed: {(probe.stderr or probe.stdout).strip().splitlines()[-1:]})")
    torch_spec = os.environ.get("TORCH_SPEC", "torch==2.13.0")
    if torch_spec != "skip":
        r = _run([py, "-m", "pip", "install", "-q", *torch_spec.split()], 600, env=env)
        assert r.returncode == 0, f"pip install {torch_spec} failed:\n{r.stderr[-3000:]}"
    r = _run([py, "-m", "pip", "install", "-q", str(project)], 900, env=env)
    assert r.returncode == 0, f"pip install <pyproject> failed:\n{r.stderr[-3000:]}"
    r = _run([py, "-m", "pip", "check"], 120, env=env)
    assert r.returncode == 0, f"pip check:\n{r.stdout}{r.stderr}"

    run_env = {**env, "MUJOCO_GL": env.get("MUJOCO_GL", "egl"), "HF_HUB_OFFLINE": "1"}
    r = _run([py, "-c", IMPORT_ALL], 600, env=run_env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert str(venv) in got["file"] and "site-packages" in got["file"]  # not the source tree
    assert got["errors"] == {}, got["errors"]
    assert set(got["modules"]) == _source_modules()  # the wheel holds every module
    assert "weights.safetensors" in got["mini_weights"]  # and the shipped mini VLM
    r = _run([py, "-m", "mrest", "--help"], 300, env=run_env, cwd=tmp_path)
    assert r.returncode == 0 and "export-model" in r.stdout, r.stderr[-2000:]
    r = _run([str(venv / "bin" / "mrest"), "--version"], 120, env=run_env, cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.startswith("mrest "), r.stderr[-2000:]

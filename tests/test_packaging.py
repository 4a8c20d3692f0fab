"""A plain (not editable) `pip install .` works from any directory.

The project is installed into a fresh venv that sees this interpreter's site-packages
(numpy, scipy, osqp, zenoh, pymavlink are not downloaded again; the source tree is not
on its path), then fw-reproduce flies the published circle figure for MFPC-L1 from another
directory, reading gains.toml from the installed package, and `pip check` is clean.
pip builds the wheel in an isolated environment, as a user's `pip install .` does, so the
build backend (setuptools) comes from the package index or pip's cache.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

pytestmark = pytest.mark.packaging

SOURCE = Path(__file__).resolve().parents[1]
_SKIP = shutil.ignore_patterns(".git", ".venv", "__pycache__", "build", "*.egg-info",
                               ".pytest_cache", ".ruff_cache")


def _run(argv: list[str], cwd: Path, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout_s, check=False)


def test_a_plain_pip_install_flies_the_published_figure(tmp_path) -> None:
    source, venv, elsewhere = tmp_path / "src", tmp_path / "venv", tmp_path / "elsewhere"
    shutil.copytree(SOURCE, source, ignore=_SKIP)
    elsewhere.mkdir()
    r = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp_path)
    assert r.returncode == 0, r.stderr
    python = venv / "bin" / "python"
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()"
                      "['purelib'])"], tmp_path).stdout.strip())
    (site / "existing_packages.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")

    r = _run([str(python), "-m", "pip", "install", "--no-deps", "--quiet", str(source)],
             elsewhere, timeout_s=240.0)
    assert r.returncode == 0, r.stdout + r.stderr
    r = _run([str(python), "-c", "import importlib.util as u, companion, fwuav_tools; "
              "from companion.controllers.gains import DEFAULT_GAINS_PATH as g; "
              "print(companion.__file__, fwuav_tools.__file__, g.is_file(), "
              "u.find_spec('tools'))"], elsewhere)
    assert r.returncode == 0, r.stderr
    companion_file, tools_file, gains_found, generic = r.stdout.split()
    assert companion_file.startswith(str(site)) and tools_file.startswith(str(site))
    assert gains_found == "True" and generic == "None"

    r = _run([str(venv / "bin" / "fw-reproduce"), "--scenario", "circle", "--controllers",
              "mfpc-l1", "--check-readme", str(SOURCE / "docs" / "results.md")], elsewhere)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "every published figure of these runs agrees" in r.stdout
    r = _run([str(python), "-m", "pip", "check"], elsewhere)
    assert r.returncode == 0, r.stdout + r.stderr

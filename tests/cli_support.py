"""Run one of the project's modules as a real subprocess, output captured."""

from __future__ import annotations

import subprocess
import sys


def run_module(module: str, *args: str, timeout_s: float = 300.0
               ) -> subprocess.CompletedProcess[str]:
    """`python -m module args...`; never raises on a non-zero exit (tests check it)."""
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True,
                          text=True, timeout=timeout_s, check=False)

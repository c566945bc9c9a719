"""The code is ruff-clean and mypy-clean under the project's configuration.

Marked ``static`` (``python -m pytest -m static``; ``.ci/run`` runs it after the default
suite): mypy takes about 25 s from a cold cache, the tests with the code.
"""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ["formation_lib", "services", "bench", "examples", "tests"]

pytestmark = pytest.mark.static


def test_ruff_finds_nothing() -> None:
    out = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "."],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_mypy_finds_nothing() -> None:
    # A cache outside the tree keeps a clean clone clean.
    out = subprocess.run([sys.executable, "-m", "mypy", "--cache-dir", "/dev/null", *PACKAGES],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]

"""Fault tests: real processes, each bounded in time; marked ``faults`` (run by .ci/run
after the default suite). With FORMATION_FAULT_REPORT=path the measurements of the
run are written there as JSON (docs/reliability.md is made from them)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    here = Path(__file__).parent
    for item in items:
        if here in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.faults)


@pytest.fixture(scope="session")
def report() -> Iterator[dict[str, Any]]:
    out: dict[str, Any] = {}
    yield out
    path = os.environ.get("FORMATION_FAULT_REPORT")
    if path:
        Path(path).write_text(json.dumps(out, indent=1, sort_keys=True))

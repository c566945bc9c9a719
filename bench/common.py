"""Shared by the benchmarks: repeats and medians, processes, the machine, the report."""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from datetime import date
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "performance.md"


def median_of(fn: Callable[[], float], repeats: int) -> tuple[float, list[float]]:
    """Median of ``repeats`` calls of ``fn`` (and all values)."""
    vals = [fn() for _ in range(repeats)]
    return statistics.median(vals), vals


def pct(values: Sequence[float], q: float) -> float:
    """The q-th percentile (0..100), nearest rank."""
    s = sorted(values)
    if not s:
        return float("nan")
    k = min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))
    return s[k]


def machine() -> str:
    cpus = os.cpu_count()
    return (f"{date.today().isoformat()}, {platform.machine()}, {cpus} CPUs, Python "
            f"{platform.python_version()}, {platform.platform()}")


def py(*args: str, env: dict[str, str] | None = None, log: Path | None = None
       ) -> subprocess.Popen[bytes]:
    """``python <args>`` from the repository root."""
    out = open(log, "wb") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    p = subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=out,
                         stderr=subprocess.STDOUT, env={**os.environ, **(env or {})})
    if log is not None:
        out.close()  # type: ignore[union-attr]
    return p


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, s (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def memory(pid: int) -> tuple[float, float]:
    """RSS and USS (private pages) of a process, MB (Linux smaps_rollup)."""
    vals: dict[str, int] = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
        k, v = line.split(":", 1)
        vals[k] = int(v.split()[0])
    uss = vals.get("Private_Clean", 0) + vals.get("Private_Dirty", 0)
    return vals.get("Rss", 0) / 1024, uss / 1024


def wait_until(pred: Callable[[], Any], timeout: float, what: str, poll: float = 0.01) -> Any:
    end = time.monotonic() + timeout
    while True:
        got = pred()
        if got:
            return got
        if time.monotonic() > end:
            raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    """A markdown table (also what the console shows)."""
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        out.append("| " + " | ".join(_fmt(x) for x in r) + " |")
    return out


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        if x != x:
            return "—"
        if abs(x) >= 100:
            return f"{x:,.0f}".replace(",", " ")
        if abs(x) >= 1:
            return f"{x:.2f}"
        return f"{x:.3g}"
    return str(x)


def write_section(title: str, lines: Sequence[str]) -> None:
    """Replace (or append) the ``## title`` section of docs/performance.md."""
    section = "\n".join([f"## {title}", "", *lines]).rstrip() + "\n"
    text = DOC.read_text() if DOC.exists() else "# Performance\n\n"
    start = text.find(f"## {title}")
    if start >= 0:
        end = text.find("\n## ", start + 1)
        text = text[:start] + section + ("\n" + text[end + 1:] if end >= 0 else "")
    else:
        text = text.rstrip() + "\n\n" + section
    DOC.write_text(text)

"""What the README and docs tell a user to type works: the Python examples run, every
command in a shell block parses, every ``formation`` subcommand named exists, every file
named exists, and CI runs the README's own install and test commands."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from services.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)


def blocks(lang: str) -> list[tuple[str, str]]:
    return [(p.name, m.group(2)) for p in DOCS for m in FENCE.finditer(p.read_text())
            if m.group(1) == lang]


def shell_commands(text: str) -> list[list[str]]:
    """The ``formation ...`` commands of a shell block, one per line, with loop variables
    given a value and the trailing ``&`` and comments dropped."""
    out = []
    for line in text.splitlines():
        words = shlex.split(line.replace("$r", "R1"), comments=True)
        if words and words[-1] == "&":
            words = words[:-1]
        if words[:1] == ["formation"]:
            out.append(words[1:])
    return out


def subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_the_python_examples_run() -> None:
    found = blocks("python")
    assert found, "no python block in the README or docs"
    for name, code in found:
        exec(compile(code, name, "exec"), {})  # noqa: S102 - our own docs


def test_every_command_in_a_shell_block_parses() -> None:
    cmds = [c for _, text in blocks("bash") for c in shell_commands(text)]
    assert len(cmds) >= 10, cmds
    parser = build_parser()
    for words in cmds:
        try:
            parser.parse_args(words)
        except SystemExit as exc:
            pytest.fail(f"`formation {shlex.join(words)}` does not parse (exit {exc.code})")


def test_every_formation_subcommand_named_exists() -> None:
    names = set(subcommands())
    named = {m.group(1) for p in DOCS
             for m in re.finditer(r"`formation ([a-z]+)", p.read_text())}
    assert named, "no formation command named"
    assert named <= names, f"named but not a subcommand: {sorted(named - names)}"


def test_every_file_named_exists() -> None:
    pat = re.compile(r"(?<![\w/.])((?:examples|docs|tests|bench|services|formation_lib|zenoh)"
                     r"/[\w./-]*\w)")
    missing = []
    for p in DOCS:
        # (Blocks without a language are sample output, such as an error naming its file.)
        text = FENCE.sub(lambda m: m.group(0) if m.group(1) else "", p.read_text())
        for m in pat.finditer(text):
            path = m.group(1)
            if "*" not in path and not (ROOT / path).exists():
                missing.append(f"{p.name}: {path}")
    assert not missing, missing


def test_ci_runs_the_readme_install_and_test_commands() -> None:
    first = blocks("bash")[0][1]
    readme = [line.split("#")[0].strip() for line in first.splitlines() if line.strip()]
    assert readme[0].startswith("python -m pip install") and readme[1] == "python -m pytest"
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert readme[0] in ci and readme[1] in ci
    assert ci.index(readme[0]) < ci.index(readme[1])

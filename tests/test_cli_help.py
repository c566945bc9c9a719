"""The command line as a person meets it: every command and option explained, examples
that parse, defaults shown, and no traceback from the commands a person tries first."""

from __future__ import annotations

import argparse
import math
import shlex
import subprocess
import sys

import pytest

from services.cli import build_parser
from services.cli.common import HelpFormatter, _turn_rate
from services.procs import free_port


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


COMMANDS = _commands()


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_option_has_help_and_every_command_examples(name: str) -> None:
    p = COMMANDS[name]
    silent = [a.dest for a in p._actions if not a.help and a.dest != "help"]
    assert not silent, f"formation {name}: options without help: {silent}"
    assert p.epilog and p.epilog.startswith("examples:"), f"formation {name}: no examples"
    fmt = HelpFormatter(prog=name)
    for a in p._actions:  # a default worth showing is shown
        if a.option_strings and a.default not in (None, False, argparse.SUPPRESS, "", []):
            assert "default" in fmt._get_help_string(a), (name, a.dest)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_example_parses(name: str) -> None:
    parser = build_parser()
    lines = [ln.strip() for ln in (COMMANDS[name].epilog or "").splitlines()[1:] if ln.strip()]
    assert lines
    for line in lines:
        words = shlex.split(line.split(" > ")[0])
        assert words[:2] == ["formation", name], line
        args, extra = parser.parse_known_args(words[1:])
        assert not extra or name == "bench", line  # (the bench takes its suite's flags)


def test_the_top_help_has_no_markup_and_the_router_no_fleet() -> None:
    top = build_parser().format_help()
    assert "``" not in top and "Co-simulation of mobile-robot formations" in top
    assert "--fleet" not in COMMANDS["router"].format_help()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["router", "--fleet", "x"])


def test_turn_rates_are_degrees_unless_they_say_rad() -> None:
    assert _turn_rate("120") == pytest.approx(math.radians(120))
    assert _turn_rate("2rad") == 2.0
    args = build_parser().parse_args(["robot", "--id", "r1", "--pose", "0,0,0"])
    assert args.omega_max == 2.0  # (the default, 2 rad/s, unchanged)
    for bad in ("x", "0", "-5"):
        with pytest.raises(argparse.ArgumentTypeError, match="expected a number > 0"):
            _turn_rate(bad)


def _run(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "services.cli", *argv], capture_output=True,
                          text=True, timeout=60)


def test_commands_with_no_fleet_to_answer_say_what_to_check() -> None:
    """``formation graph`` (or stats, sim, shape) with nothing running: a hint, no
    traceback."""
    where = ["--mode", "client", "--connect", f"tcp/127.0.0.1:{free_port()}"]
    res = _run("graph", "--timeout", "0.5", *where)  # (after its 3 s of retries)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "is a router listening there?" in res.stderr
    # Through a router, with no coordinator behind it:
    port = free_port()
    router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen",
                               f"tcp/127.0.0.1:{port}", "-q"])
    try:
        where = ["--mode", "client", "--connect", f"tcp/127.0.0.1:{port}"]
        for argv in (["graph"], ["sim"], ["shape", "line"], ["stats"]):
            for _ in range(100):  # until the router listens (it takes a moment to start)
                res = _run(*argv, "--timeout", "0.5", *where)
                if "Unable to connect" not in res.stderr:
                    break
            assert res.returncode == 1, (argv, res.stderr)
            assert "Traceback" not in res.stderr, res.stderr
            assert "is a fleet 'demo' running" in res.stderr or "no robot is alive" in \
                res.stderr, res.stderr
    finally:
        router.terminate()
        router.wait(10)


@pytest.mark.parametrize("argv", [
    ["plan", "--pose", "5,-4,143deg", "--target", "1,1", "--heading", "-45", "--v-max", "1"],
    ["acl", "--robots", "r1,r2", "--credentials", "/app/zenoh/credentials.txt"],
    ["--help"], ["--version"],
])
def test_first_commands_run_without_a_traceback(argv: list[str]) -> None:
    res = _run(*argv)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    assert res.stdout

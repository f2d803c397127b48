"""README: the two leading shell blocks are the install/replay and test commands, and every
``handeye`` command the README shows exists and parses (not a full re-run)."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from irhandeye.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text()


def _blocks(text: str, langs=("sh", "bash")):
    return [m.group(2) for m in re.finditer(r"^```(\w*)\n(.*?)^```$", text, re.S | re.M) if m.group(1) in langs]


def _commands(block: str):
    """Commands of a shell block as argv lists (continuations joined, comments dropped,
    split at ``&&``, ``;``, ``&`` and ``|`` outside quotes)."""
    joined = re.sub(r"\\\n\s*", " ", block)
    for line in joined.splitlines():
        lex = shlex.shlex(line, posix=True, punctuation_chars=";&|")
        lex.whitespace_split = True
        lex.commenters = "#"
        argv = []
        for tok in lex:
            if tok in (";", "&", "&&", "|", "||"):
                if argv:
                    yield argv
                argv = []
            else:
                argv.append(tok)
        if argv:
            yield argv


HANDEYE = [argv for b in _blocks(README) for argv in _commands(b) if argv[0] == "handeye"]


def test_the_two_leading_blocks():
    first, second = _blocks(README)[:2]
    cmds1, cmds2 = list(_commands(first)), list(_commands(second))
    assert ["pip", "install", "-e", "."] in cmds1
    replay = [c for c in cmds1 if c[:2] == ["handeye", "replay"]]
    assert replay, "the first block must run handeye replay"
    assert (ROOT / replay[0][2] / "session.yaml").is_file()  # a bundled fixture
    assert ["pip", "install", "-e", ".[test,plot]"] in cmds2
    assert any("pytest" in c for c in cmds2)


def test_ci_runs_the_second_block():
    """.ci/run extracts the block with awk; it must be the README's second block."""
    script = (ROOT / ".ci" / "run").read_text()
    awk = re.search(r"awk '([^']*)' README\.md", script).group(1)
    got = subprocess.run(["awk", awk, str(ROOT / "README.md")], capture_output=True, text=True, check=True).stdout
    assert got.strip() == _blocks(README)[1].strip()


def test_readme_names_commands():
    assert len(HANDEYE) >= 10
    names = {argv[1] for argv in HANDEYE}
    assert {"replay", "record", "calibrate", "report", "robot-sim"} <= names


@pytest.mark.parametrize("argv", HANDEYE, ids=lambda a: " ".join(a[:3]))
def test_each_handeye_command_parses(argv):
    parser = build_parser()
    try:
        args = parser.parse_args(argv[1:])
    except SystemExit as exc:  # argparse rejects unknown subcommands and options with exit 2
        pytest.fail(f"README command does not parse ({exc.code}): {' '.join(argv)}")
    assert args.command == argv[1]


def test_named_subcommands_have_help():
    table = re.findall(r"`handeye ([a-z-]+)", README)
    for name in sorted(set(table) | {a[1] for a in HANDEYE}):
        p = subprocess.run([sys.executable, "-m", "irhandeye", name, "--help"], capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 0 and "usage: handeye" in p.stdout, (name, p.stderr)


def test_fixture_paths_in_the_readme_exist():
    paths = {p.rstrip(".") for p in re.findall(r"fixtures/[A-Za-z0-9_.+-]+", README)}
    assert "fixtures/approach-35" in paths
    for path in paths:
        assert (ROOT / path).exists(), path

"""The README's commands work as written from a fresh clone: every `rig` line parses, every program it names
is where it says, every `make` target exists, and the cheap ones (help forms, file-free commands) run."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from rig.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
VENV_BIN = ".venv/bin/"
# Commands of other programs, shown for context (they are not ours to run here).
FOREIGN = ("ros2 ",)
# File-free commands: they need no input file, hardware or network, and take a second or two.
FILE_FREE = (("calibrate", "board"), ("devices",))


def _blocks(language: str) -> list[str]:
    """The fenced blocks of `language`, list-indented ones too, without their indent."""
    blocks = re.findall(rf"^( *)```{language}\n(.*?)^ *```", README, re.S | re.M)
    return ["".join(line[len(indent):] for line in block.splitlines(keepends=True)) for indent, block in blocks]


def _sh_commands() -> list[list[str]]:
    """Each command line of the ```sh blocks (continuations joined, comments dropped), split as a shell would."""
    commands = []
    for block in _blocks("sh"):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words and not line.startswith(FOREIGN):
                commands.append(words)
    return commands


def _inline_venv_commands() -> list[list[str]]:
    """Commands quoted in the prose as `.venv/bin/...` (the ones a reader copies)."""
    return [shlex.split(span) for span in re.findall(r"`(\.venv/bin/[^`]+)`", README) if "..." not in span]


COMMANDS = _sh_commands() + _inline_venv_commands()
RIG = [words[1:] for words in COMMANDS if words[0] == VENV_BIN + "rig"]


def test_the_readme_has_commands_to_check():
    assert len(RIG) >= 20 and any(w[0] == "make" for w in COMMANDS)


def test_every_command_runs_from_the_clone_without_activating_anything():
    """A program is `make`, or in .venv/bin (the README never activates the venv), and it is installed there."""
    for words in COMMANDS:
        program = words[0]
        assert program == "make" or program.startswith(VENV_BIN), f"not runnable as written: {shlex.join(words)}"
        if program.startswith(VENV_BIN):
            assert (Path(sys.executable).parent / program[len(VENV_BIN):]).exists(), f"no {program}"
    # A bare `rig ...` or `rerun ...` on real files reads as a command to run: it must be .venv/bin/... too.
    bare = re.findall(r"(?<![\w/.-])((?:rig|rerun) [^`\n)]*?\.(?:mcap|rrd|json|raw)\b[^`\n)]*)", README)
    runnable = [b for b in bare if not re.search(r"\.\.\.|[A-Z]{3,}", b)]
    assert not runnable, f"give these as .venv/bin/...: {runnable}"


def test_every_make_target_exists():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([\w-]+):", makefile, re.M))
    for words in COMMANDS:
        if words[0] == "make":
            assert set(words[1:]) <= targets, f"unknown make target in {shlex.join(words)}"
    for target in re.findall(r"`make ([\w-]+)`", README):
        assert target in targets, target


@pytest.mark.parametrize("argv", RIG, ids=[" ".join(a)[:60] for a in RIG])
def test_every_rig_command_parses(argv):
    try:
        build_parser().parse_args(argv)
    except SystemExit as stop:
        pytest.fail(f"`rig {shlex.join(argv)}` does not parse (exit {stop.code})")


@pytest.mark.parametrize("command", sorted({tuple(a[:2]) if a[0] == "calibrate" else (a[0],) for a in RIG}))
def test_each_command_s_help_runs(command):
    proc = subprocess.run([sys.executable, "-m", "rig.cli", *command, "--help"], capture_output=True, text=True,
                          check=False, timeout=60)
    assert proc.returncode == 0 and "usage: rig" in proc.stdout, proc.stderr


def test_python_entry_points_answer_help():
    modules = sorted(set(re.findall(r"python -m (inference\.\w+)", README)))
    scripts = sorted({w[1] for w in COMMANDS if w[0] == VENV_BIN + "python" and w[1].endswith(".py")})
    assert modules and scripts
    for target in [["-m", m] for m in modules] + [[s] for s in scripts]:
        proc = subprocess.run([sys.executable, *target, "--help"], cwd=ROOT, capture_output=True, text=True,
                              check=False, timeout=120)
        assert proc.returncode == 0 and "usage:" in proc.stdout, (target, proc.stderr[-500:])


def test_python_blocks_compile():
    blocks = _blocks("python")
    assert blocks
    for block in blocks:
        compile(block, "README.md", "exec")


@pytest.mark.parametrize("argv", [a for a in RIG if any(tuple(a[:len(f)]) == f for f in FILE_FREE)])
def test_file_free_commands_run_as_written(argv, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "rig.cli", *argv], cwd=tmp_path, capture_output=True, text=True,
                          check=False, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr

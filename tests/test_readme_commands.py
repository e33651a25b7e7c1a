"""Every command line the README shows still parses: a renamed flag, target or param fails here.

Commands come from the ``bash`` blocks of the README and docs/results.md and from their inline
code spans that start with a known program.  Each is checked without running the long job it
starts: ``make`` targets with ``make -n``; ``mvp``, ``dvc``, ``dask``, ``pip`` and ``python
<script>`` by asking the program for ``--help`` of the same sub-command and requiring every flag
the README uses to appear in it; ``-S``/``--set-param`` overrides must name a key of
params.yaml (``++`` may add one); pip extras must exist in pyproject.toml.
"""

from __future__ import annotations

import functools
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml

from tests.conftest import REPO

PROGRAMS = ("make", "mvp", "dvc", "dask", "python", ".venv/bin/pip")
README = (REPO / "README.md").read_text()
#: the README's full record of results (moved out of it in session 25): its commands are checked too
RECORD = (REPO / "docs" / "results.md").read_text()


def _logical_lines(block: str) -> list[str]:
    joined = re.sub(r"\\\n\s*", " ", block)
    out = []
    for line in joined.splitlines():
        line = " ".join(line.split(" #")[0].strip().rstrip("&").split())
        if line and not line.startswith("#"):
            out.append(line)
    return out


def readme_commands(text: str = README) -> list[str]:
    cmds: list[str] = []
    for m in re.finditer(r"```bash\n(.*?)```", text, re.S):
        cmds += _logical_lines(m.group(1))
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    for span in re.findall(r"`([^`\n]+)`", prose):
        if span.split()[0] in PROGRAMS and len(span.split()) > 1 and "…" not in span:
            cmds.append(span.strip())
    cmds = [c for c in cmds if c.split()[0] in PROGRAMS]
    return list(dict.fromkeys(cmds))


def _flags(tokens: list[str]) -> list[str]:
    """Option names used: ``--foo=1`` -> ``--foo``; negative numbers are values, not flags."""
    out = []
    for t in tokens:
        if t.startswith("-") and not re.fullmatch(r"-[\d.]+", t):
            out.append(t.split("=")[0])
    return out


@functools.cache
def _help(prefix: tuple[str, ...]) -> str:
    r = subprocess.run([*prefix, "--help"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"`{' '.join(prefix)} --help` failed: {r.stderr[-500:]}"
    return r.stdout + r.stderr


def _subcommand(tokens: list[str], depth: int) -> tuple[list[str], list[str]]:
    """Split into (program + sub-commands, arguments): sub-commands are the leading bare words."""
    words = [tokens[0]]
    for t in tokens[1:]:
        if len(words) > depth or t.startswith("-") or re.search(r"[=:/.]", t):
            break
        words.append(t)
    return words, tokens[len(words) :]


def _params_keys() -> set[str]:
    raw = yaml.safe_load((REPO / "params.yaml").read_text())
    keys = set()

    def walk(d, prefix):
        for k, v in d.items():
            keys.add(prefix + k)
            if isinstance(v, dict):
                walk(v, prefix + k + ".")

    walk(raw, "")
    return keys


def check_command(line: str) -> None:
    tokens = shlex.split(line)
    prog = tokens[0]
    if prog == "make":
        targets = [t for t in tokens[1:] if "=" not in t]
        r = subprocess.run(["make", "-n", *targets], cwd=REPO, capture_output=True, text=True)
        assert r.returncode == 0, f"`{line}`: {r.stderr.strip()}"
        return
    if prog == "python":
        script = REPO / tokens[1]
        assert script.is_file(), f"`{line}`: no script {tokens[1]}"
        words, args = [sys.executable, tokens[1]], tokens[2:]
    elif prog == ".venv/bin/pip":
        words, args = [sys.executable, "-m", "pip", tokens[1]], tokens[2:]
        extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"][
            "optional-dependencies"
        ]
        for spec in re.findall(r"\.\[([^\]]+)\]", line):
            for extra in spec.split(","):
                assert extra in extras, f"`{line}`: pyproject.toml has no extra {extra!r}"
    else:
        depth = {"mvp": 1, "dask": 1, "dvc": 2}[prog]
        words, args = _subcommand(tokens, depth)
        if prog == "dvc" and len(words) == 3 and words[2] not in _help(tuple(words[:2])):
            words = words[:2]
            args = tokens[2:]
    helptext = _help(tuple(words))
    for flag in _flags(args):
        assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", helptext), (
            f"`{line}`: `{' '.join(words)}` has no option {flag}"
        )
    if prog == "dvc":
        keys = _params_keys()
        for i, t in enumerate(args):
            if t in ("-S", "--set-param") and i + 1 < len(args):
                key = args[i + 1].split("=")[0]
                if not key.startswith("++"):
                    assert key.lstrip("+") in keys, f"`{line}`: params.yaml has no key {key}"


README_COMMANDS = readme_commands()
COMMANDS = list(dict.fromkeys(README_COMMANDS + readme_commands(RECORD)))


def test_the_readme_shows_the_quick_start_and_more():
    assert README_COMMANDS[:2] == ["make repro", "make test"]
    assert len(README_COMMANDS) >= 10
    assert len(COMMANDS) > len(README_COMMANDS)  # docs/results.md adds its own


@pytest.mark.slow  # ~40 `--help` calls of dvc, dask and the benchmarks: a minute or more
@pytest.mark.parametrize("line", COMMANDS)
def test_readme_command_parses(line):
    check_command(line)


@pytest.mark.parametrize(
    "line",
    [
        "dvc repro -S compute.scheduler=tcp://head:8786",  # dvc repro has no -S
        "mvp predict --depht d.png",  # renamed flag
        "make no-such-target",
        "dvc exp run -S scoring.no_such_key=1",
        "python benchmarks/model.py --no-such-flag",
        ".venv/bin/pip install -e '.[nope]'",
    ],
)
def test_a_broken_command_is_caught(line):
    with pytest.raises(AssertionError):
        check_command(line)


def test_commands_are_found_in_blocks_and_spans():
    text = "```bash\nmvp render \\\n  --out x   # c\ndask scheduler &\n```\nrun `dvc exp show` now"
    assert readme_commands(text) == ["mvp render --out x", "dask scheduler", "dvc exp show"]
    assert Path(REPO / "Makefile").is_file()

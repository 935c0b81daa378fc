"""Every code snippet in README.md and docs/ runs as printed.

The fenced blocks of README.md and every docs/**/*.md are extracted by their info string:

* ``python``: executed in a fresh interpreter (a subprocess, cwd a scratch folder that holds a
  ``policy.npz`` of the exported format, as ``dahl-gym export`` writes; a stand-in whose last
  layer is zero). A block that talks to ``udp://127.0.0.1:5005`` runs against a lockstep
  ``dahl-gym serve`` that this test starts on a free port, the only change made to the text.
  Blocks that need torch / stable-baselines3 or a server are marked slow.
* ``python no-run``: an outline or a template that needs hardware (its first line says why):
  compiled, every name it imports from this project must exist, and an outline
  (``# outline of MODULE``) may show only classes and members MODULE has.
* ``bash`` / ``sh``: run by bash with every external program replaced by a recorder (nothing
  is executed); each ``dahl-gym ...`` and ``python -m MODULE ...`` command the block would
  run is parsed by that command's real argparse parser (the subcommand and every option
  exist, every value is accepted), and each path into the repository it names exists.
* ``yaml`` / ``toml``: parsed; a block whose first line names a file (``# my_rig.yaml``) is
  a scenario file and is loaded by the scenario loader.
* ``text``: output (tables, logs, file listings), not run. A block without an info string is
  an error: say what it is.
"""

from __future__ import annotations

import argparse
import ast
import glob
import importlib
import os
import re
import shlex
import shutil
import subprocess
import sys
import textwrap
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>```+)(?P<info>[^`]*)$")
SHELL = {"bash", "sh", "shell", "console"}
INERT = {"text"}
SERVER_ADDRESS = "127.0.0.1:5005"
# blocks that need torch / SB3 or take over ~10 s (the env sanity suite)
SLOW_HINTS = (
    "stable_baselines3",
    "import torch",
    "agents.vec_env",
    "agents.training",
    "assert_env_ok",
)
PROJECT = ("dahl_gym", "baselines", "agents", "benchmarks", "dahl_gym_cli")
REPO_DIRS = tuple(f"{folder}/" for folder in (*PROJECT, "docs", "tests"))


@dataclass(frozen=True)
class Block:
    path: Path
    line: int  # 1-based line of the opening fence
    info: str
    text: str

    @property
    def id(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"

    @property
    def kind(self) -> str:
        return self.info.split()[0] if self.info.split() else ""


def fenced_blocks(path: Path) -> list[Block]:
    """The fenced code blocks of a Markdown file, dedented by their fence's indentation."""
    blocks, lines, i = [], path.read_text().splitlines(), 0
    while i < len(lines):
        match = FENCE.match(lines[i])
        if not match:
            i += 1
            continue
        indent, fence = match["indent"], match["fence"]
        end = next(
            (j for j in range(i + 1, len(lines)) if lines[j].strip() == fence),
            None,
        )
        assert end is not None, f"{path.relative_to(ROOT)}:{i + 1}: unclosed code fence"
        body = [line.removeprefix(indent) for line in lines[i + 1 : end]]
        blocks.append(Block(path, i + 1, match["info"].strip(), "\n".join(body) + "\n"))
        i = end + 1
    return blocks


ALL = [block for path in DOCS for block in fenced_blocks(path)]


def _of(kinds, pred=lambda block: True) -> list:
    return [
        pytest.param(b, id=b.id, marks=[pytest.mark.slow] if _is_slow(b) else [])
        for b in ALL
        if b.kind in kinds and pred(b)
    ]


def _is_slow(block: Block) -> bool:
    return block.kind == "python" and (
        any(hint in block.text for hint in SLOW_HINTS) or SERVER_ADDRESS in block.text
    )


def test_every_block_says_what_it_is():
    known = {"python", "yaml", "toml", *SHELL, *INERT}
    bad = [f"{b.id} ({b.info or 'no info string'})" for b in ALL if b.kind not in known]
    assert not bad, f"code blocks need one of {sorted(known)} as info string: {bad}"


def test_the_readme_test_command_is_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    readme = (ROOT / "README.md").read_text()
    setup = next(b for b in fenced_blocks(ROOT / "README.md") if b.kind in SHELL)
    test_lines = [line for line in setup.text.splitlines() if line.startswith("python -m pytest")]
    assert [line.split("#")[0].strip() for line in test_lines] == [ci], (ci, test_lines)
    assert len(readme.splitlines()) <= 400


# -- python ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """A working folder with what the snippets say the reader has made: policy.npz, and
    my_arm/model.yaml (what `dahl-gym identify` wrote: a committed identified model)."""
    import shutil

    from benchmarks.hardware_timing import stand_in_policy

    folder = tmp_path_factory.mktemp("snippets")
    stand_in_policy(folder / "policy.npz", hidden=16)
    (folder / "my_arm").mkdir()
    shutil.copy(
        ROOT / "agents" / "sweeps" / "lab-identified-model.yaml", folder / "my_arm" / "model.yaml"
    )
    (folder / "runs").mkdir()
    return folder


def _env() -> dict:
    path = os.environ.get("PYTHONPATH", "")
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), path) if p),
    }


@pytest.mark.parametrize("block", _of({"python"}, lambda b: "no-run" not in b.info.split()))
def test_python_block_runs(block: Block, scratch: Path, tmp_path: Path):
    text = block.text
    server = None
    if SERVER_ADDRESS in text:
        from dahl_gym.hardware.launch import ServerProcess

        server = ServerProcess(["--mode", "lockstep"]).start()
        text = text.replace(SERVER_ADDRESS, "{}:{}".format(*server.address))
    script = tmp_path / "snippet.py"
    script.write_text(text)
    try:
        done = subprocess.run(
            [sys.executable, str(script)],
            check=False,
            cwd=scratch,
            env=_env(),
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        if server is not None:
            server.stop()
    assert done.returncode == 0, f"{block.id} failed:\n{text}\n{done.stderr[-3000:]}"


@pytest.mark.parametrize("block", _of({"python"}, lambda b: "no-run" in b.info.split()))
def test_python_outline_compiles_and_its_imports_exist(block: Block):
    first = block.text.lstrip().splitlines()[0]
    assert first.startswith("#"), f"{block.id}: a no-run block's first line says why it cannot run"
    tree = ast.parse(block.text, filename=block.id)
    outline = re.match(r"#\s*outline of ([\w.]+)", first)
    if outline:  # every class and method it shows exists there
        module = importlib.import_module(outline.group(1))
        for node in tree.body:
            if isinstance(node, ast.ClassDef):
                real = getattr(module, node.name, None)
                assert real is not None, f"{block.id}: {outline.group(1)} has no {node.name}"
                for item in node.body:
                    name = getattr(item, "name", None) or getattr(
                        getattr(item, "target", None), "id", None
                    )
                    assert (
                        name is None
                        or hasattr(real, name)
                        or name in getattr(real, "__annotations__", {})
                    ), f"{block.id}: {node.name} has no {name}"
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.ImportFrom)
            and node.module
            and node.module.split(".")[0] in PROJECT
        ):
            module = importlib.import_module(node.module)
            missing = [a.name for a in node.names if not hasattr(module, a.name)]
            assert not missing, f"{block.id}: {node.module} has no {missing}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in PROJECT:
                    importlib.import_module(alias.name)


# -- yaml, toml -----------------------------------------------------------------------------


@pytest.mark.parametrize("block", _of({"yaml", "toml"}))
def test_config_block_parses(block: Block, tmp_path: Path):
    data = yaml.safe_load(block.text) if block.kind == "yaml" else tomllib.loads(block.text)
    assert isinstance(data, dict), block.id
    named = re.match(r"#\s*(\S+\.(?:ya?ml|toml))\b", block.text.lstrip())
    if named:
        from dahl_gym.scenarios import get_scenario

        path = tmp_path / named.group(1)
        path.write_text(block.text)
        get_scenario(str(path))


# -- shell ----------------------------------------------------------------------------------

RECORDER = r"""
PATH=/nonexistent-so-nothing-external-runs
__record() {  # one write per command: a block's background jobs (&) must not interleave
    local a s=""; for a in "$@"; do s+="$a"$'\037'; done; printf '%s\036' "$s" >> "$__REC"
}
command_not_found_handle() { __record "$@"; return 0; }
dahl-gym() { __record dahl-gym "$@"; }
python() { __record python "$@"; }
python3() { __record python "$@"; }
nice() { [ "$1" = -n ] && shift 2; "$@"; }
taskset() { shift 2; "$@"; }
kill() { :; }
wait() { :; }
cd() { :; }
"""


def recorded_commands(block: Block, folder: Path) -> list[list[str]]:
    """The commands a shell block would run, each as its argv (nothing external is run)."""
    record = folder / "record"
    record.write_text("")
    script = RECORDER + "\n" + block.text + "\nbuiltin wait\n"
    done = subprocess.run(
        [shutil.which("bash") or "/bin/bash", "-c", script],
        check=False,
        cwd=folder,
        env={"__REC": str(record), "HOME": str(folder)},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0 and not done.stderr, (
        f"{block.id}: bash could not run the block: {done.stderr}"
    )
    entries = record.read_text().split("\036")
    return [entry.split("\037")[:-1] for entry in entries if entry]


class _Parsed(Exception):
    def __init__(self, namespace):
        self.namespace = namespace


def parse_with_real_parser(module_name: str, argv: list[str], monkeypatch, capsys) -> None:
    """Call ``module.main(argv)`` with argparse stopped right after a successful parse."""
    real = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        raise _Parsed(real(self, args, namespace))

    module = importlib.import_module(module_name)
    if not hasattr(module, "main"):
        module = importlib.import_module(module_name + ".__main__")
    with monkeypatch.context() as patch:
        patch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
        try:
            module.main(argv)
        except _Parsed:
            return
        except SystemExit as exc:
            err = capsys.readouterr().err
            assert exc.code in (0, None), (
                f"{module_name} {shlex.join(argv)}: exit {exc.code}\n{err}"
            )
            return
    pytest.fail(f"{module_name}.main returned without parsing its arguments")


def check_repo_paths(argv: list[str], where: str) -> None:
    for arg in argv:
        value = arg.split("=", 1)[1] if arg.startswith("--") and "=" in arg else arg
        for part in value.split(","):
            if part.startswith(REPO_DIRS) and not glob.glob(str(ROOT / part)):
                pytest.fail(f"{where}: {part} is not in the repository")


def _commands_of(argv: list[str]) -> tuple[str, list[str]] | None:
    """(module, arguments) of a command this project parses, else None."""
    if argv[0] == "dahl-gym":
        return "dahl_gym_cli", argv[1:]
    if (
        argv[0] == "python"
        and len(argv) > 2
        and argv[1] == "-m"
        and argv[2].split(".")[0] in PROJECT
    ):
        return argv[2], argv[3:]
    return None


@pytest.mark.parametrize("block", _of(SHELL))
def test_shell_block_commands_parse(block: Block, tmp_path: Path, monkeypatch, capsys):
    (tmp_path / "runs").mkdir()
    commands = recorded_commands(block, tmp_path)
    assert commands, f"{block.id}: the block runs no command"
    for argv in commands:
        where = f"{block.id}: {shlex.join(argv)}"
        check_repo_paths(argv[1:], where)
        if argv[0] == "python" and len(argv) > 1 and argv[1].endswith(".py"):
            assert (ROOT / argv[1]).exists() or argv[1].startswith("my_"), where
        found = _commands_of(argv)
        if found is not None:
            parse_with_real_parser(*found, monkeypatch, capsys)


def test_the_recorder_sees_loops_and_the_parser_refuses_a_bad_option(tmp_path, monkeypatch, capsys):
    """The shell check can fail: a wrong option and a missing repository path are caught."""
    block = Block(
        ROOT / "README.md",
        0,
        "bash",
        textwrap.dedent(
            """\
            for s in 0 1; do dahl-gym reproduce --out runs/r$s & done
            until grep -q listening runs/x.log; do sleep 1; done
            """
        ),
    )
    (tmp_path / "runs").mkdir()
    commands = recorded_commands(block, tmp_path)
    assert sorted(c for c in commands if c[0] == "dahl-gym") == [
        ["dahl-gym", "reproduce", "--out", "runs/r0"],
        ["dahl-gym", "reproduce", "--out", "runs/r1"],
    ]
    parse_with_real_parser("dahl_gym_cli", ["reproduce", "--out", "x"], monkeypatch, capsys)
    with pytest.raises(AssertionError, match="exit 2"):
        parse_with_real_parser(
            "dahl_gym_cli", ["reproduce", "--no-such-option"], monkeypatch, capsys
        )
    with pytest.raises(pytest.fail.Exception, match="not in the repository"):
        check_repo_paths(["agents/sweeps/no-such-sweep.yml"], "x")


def test_the_architecture_diagram_script_draws(tmp_path):
    """docs/make_architecture.py (the committed docs/img/architecture.png) runs and writes a PNG."""
    out = tmp_path / "architecture.png"
    done = subprocess.run(
        [
            sys.executable,
            str(ROOT / "docs" / "make_architecture.py"),
            "--out",
            str(out),
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (ROOT / "docs" / "img" / "architecture.png").exists()

"""The layers of docs/architecture.md, checked on the source (imports) and in fresh
interpreters (what an import actually loads)."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path, package: str) -> set[str]:
    """Absolute module names a file imports (relative imports resolved against ``package``),
    by statement or by ``importlib.import_module("name")`` / ``__import__("name")``."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            name = node.args[0].value
            if called in ("import_module", "__import__") and isinstance(name, str):
                found.add(name)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                found.add(f"{base}.{node.module}" if node.module else base)
            else:
                found.add(node.module)
    return found


def _package_of(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts if parts[-1] == "__init__" and parts.pop() is not None else parts)


def _modules(folder: str):
    for path in sorted((ROOT / folder).rglob("*.py")):
        yield (
            path,
            _imports(
                path,
                _package_of(path)
                if path.name == "__init__.py"
                else _package_of(path.parent / "__init__.py"),
            ),
        )


@pytest.mark.parametrize("folder, forbidden", [
    ("dahl_gym", ("baselines", "agents", "dahl_gym_cli")),  # baselines register by entry point
    ("dahl_gym/envs", ("dahl_gym.hardware",)),
    ("dahl_gym/hardware", ("baselines", "agents", "dahl_gym.envs")),
    ("baselines", ("agents", "dahl_gym_cli", "dahl_gym.envs", "dahl_gym.hardware")),
])  # fmt: skip
def test_lower_layers_never_import_higher_ones(folder, forbidden):
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path, names in _modules(folder)
        for name in names
        if any(name == f or name.startswith(f + ".") for f in forbidden)
    ]
    assert not offenders, offenders


def test_the_import_scan_sees_relative_imports():
    names = _imports(ROOT / "dahl_gym" / "envs" / "core.py", "dahl_gym.envs")
    assert "dahl_gym.residual" in names and "dahl_gym.arm" in names


def test_the_import_scan_sees_lazy_and_dynamic_imports(tmp_path):
    """The way dahl_gym.envs.core once reached baselines (inside a method), and by name."""
    source = tmp_path / "lazy.py"
    source.write_text(
        "import importlib\n"
        "def f():\n"
        "    from baselines import make_controller\n"
        "    importlib.import_module('agents.training')\n"
        "    return __import__('dahl_gym_cli')\n"
    )
    assert {"baselines", "agents.training", "dahl_gym_cli"} <= _imports(source, "dahl_gym")


def test_import_dahl_gym_and_a_residual_env_by_name_loads_baselines_only_as_a_plugin():
    """No import of dahl_gym loads baselines; the residual env's baseline by name does, through
    dahl_gym.controller_registry's entry point (installed, or this checkout's pyproject)."""
    statement = (
        "import gymnasium as gym, dahl_gym, dahl_gym.envs.core, dahl_gym.envs.vector_env\n"
        "assert 'baselines' not in sys.modules\n"
        "env = gym.make('DahlArmResidual-v0', baseline='id-static')\n"
        "assert env.unwrapped.core.controller.name == 'id-static'"
    )
    loaded = _loaded_after(statement)
    assert "baselines" in loaded and "agents" not in {m.split(".")[0] for m in loaded}


def _loaded_after(statement: str) -> set[str]:
    code = f"import sys\n{statement}\nprint('\\n'.join(sys.modules))"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    return set(done.stdout.split())


def test_import_dahl_gym_loads_no_torch_no_env_module_no_hardware():
    loaded = _loaded_after("import dahl_gym")
    bad = {
        m
        for m in loaded
        if m.split(".")[0] in ("torch", "stable_baselines3", "agents", "dahl_gym_cli")
    }
    bad |= {m for m in loaded if m.startswith(("dahl_gym.envs.core", "dahl_gym.hardware"))}
    assert not bad, sorted(bad)


def test_the_deployable_controller_loads_numpy_and_the_encoder_not_the_env_or_torch():
    loaded = _loaded_after("import agents.controller")
    assert "dahl_gym.observation" in loaded and "dahl_gym.residual" in loaded
    bad = {
        m for m in loaded if m.split(".")[0] in ("torch", "stable_baselines3", "dahl_gym_cli")
    }  # (numba itself imports scipy)
    bad |= {
        m
        for m in loaded
        if m.startswith(("dahl_gym.envs.core", "dahl_gym.envs.residual_env", "agents.training"))
    }
    assert not bad, sorted(bad)


@pytest.mark.parametrize("interface, implementations", [
    ("dahl_gym/arm.py",
     ("dahl_gym.rig", "dahl_gym.arms", "dahl_gym.hardware.client", "dahl_gym.hardware.drivers")),
    ("dahl_gym/controller.py",
     ("baselines", "agents", "dahl_gym.residual", "dahl_gym.identification")),
])  # fmt: skip
def test_an_interface_module_imports_none_of_its_implementations(interface, implementations):
    """SB3's base_vec_env shape: the resolver (dahl_gym.arms.open_arm) lives beside the
    implementations, the interface module knows none of them."""
    names = _imports(ROOT / interface, "dahl_gym")
    offenders = sorted(n for n in names
                       if any(n == f or n.startswith(f + ".") for f in implementations))  # fmt: skip
    assert not offenders, offenders

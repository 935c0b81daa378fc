"""dahl_gym.controller_registry: controllers by name for the residual env, filled by the
controller packages (dahl_gym imports none of them)."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import baselines
from dahl_gym import controller_registry as registry
from dahl_gym.envs.core import EnvConfig

ROOT = Path(__file__).resolve().parents[1]


def test_baselines_registers_its_four_controllers_under_their_names():
    assert set(baselines.CONTROLLERS) <= set(registry.registered_controllers())
    for name in baselines.CONTROLLERS:
        made = registry.make_registered(name)
        assert isinstance(made, baselines.CONTROLLERS[name]) and made.name == name


def test_the_checkouts_pyproject_declares_the_entry_point_that_registers_them(monkeypatch):
    (entry,) = registry._source_tree_entry_points(ROOT)
    assert entry.group == registry.ENTRY_POINT_GROUP and entry.value.split(":")[0] == "baselines"
    monkeypatch.setattr(registry, "_FACTORIES", {})
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    monkeypatch.setattr(registry, "_entry_points", lambda: [entry])
    assert registry.registered_controllers() == tuple(baselines.CONTROLLERS)


def test_a_fresh_interpreter_finds_pd_dahl_by_name_without_importing_baselines():
    code = (
        "import sys, gymnasium as gym, dahl_gym\n"
        "env = gym.make('DahlArmResidual-v0', baseline='pd-dahl', duration=0.02)\n"
        "env.reset(seed=0); env.step(env.action_space.sample())\n"
        "print(env.unwrapped.core.controller.name)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["pd-dahl"]


def test_a_controller_of_a_third_package_is_a_baseline_by_name(monkeypatch):
    monkeypatch.setitem(registry._FACTORIES, "zero", lambda **kw: _Zero(**kw))
    env = gym.make("DahlArmResidual-v0", baseline="zero", baseline_kwargs={"offset": 0.25})
    env.reset(seed=0)
    assert env.unwrapped.core.controller.name == "zero"
    assert np.all(env.unwrapped.core.base == 0.25)  # its torque is the baseline's


def test_unknown_names_and_broken_plugins_are_clear(monkeypatch):
    with pytest.raises(ValueError, match="unknown baseline 'pid'; valid names: id-static"):
        EnvConfig.build("residual", baseline="pid")
    monkeypatch.setattr(registry, "_FACTORIES", {})
    monkeypatch.setattr(registry, "_plugins_loaded", False)
    broken = registry.EntryPoint("broken", "no_such_package_xyz", registry.ENTRY_POINT_GROUP)
    monkeypatch.setattr(registry, "_entry_points", lambda: [broken])
    with pytest.warns(RuntimeWarning, match="'broken'"):
        with pytest.raises(ValueError, match="no controller is registered.*pip install -e"):
            EnvConfig.build("residual", baseline="pd-dahl")
    with pytest.raises(TypeError, match="callable"):
        registry.register_controller("x", 42)


class _Zero(baselines.Controller):
    """A constant torque (a stand-in for another package's controller)."""

    name = "zero"
    state_size = 0

    def __init__(self, offset: float = 0.0) -> None:
        self.offset = offset
        super().__init__()

    def _step(self, w_d, wdot_d, q, qdot, out) -> None:
        out[...] = self.offset

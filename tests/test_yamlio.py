"""The one YAML reader (scenario, hyperparameter and sweep files, ``--hp`` values)."""

from __future__ import annotations

from pathlib import Path

import pytest

from dahl_gym.yamlio import YamlError, load_yaml


@pytest.mark.parametrize(
    "text, value",
    [("1e-3", 1e-3), ("-2.5E+4", -2.5e4), ("3.0e-4", 3e-4), (".5", 0.5), ("1_000.5", 1000.5), ("-.inf", float("-inf")),
     ("7", 7), ("true", True), ("auto_0.1", "auto_0.1"), ("e5", "e5"), ("1e", "1e"), ("[64, 64]", [64, 64])],
)  # fmt: skip
def test_floats_with_an_exponent_and_no_dot_are_floats(text, value):
    got = load_yaml(text)
    assert got == value and type(got) is type(value)


def test_file_and_text_read_the_same_and_errors_name_the_file(tmp_path):
    path = tmp_path / "hp.yml"
    path.write_text("a:\n  lr: 1e-4\n  net: [16, 16]\n")
    assert load_yaml(path) == load_yaml(path.read_text()) == {"a": {"lr": 1e-4, "net": [16, 16]}}
    assert load_yaml("") is None
    bad = tmp_path / "bad.yml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(YamlError, match="bad.yml"):
        load_yaml(bad)
    with pytest.raises(YamlError, match="nope.yml"):
        load_yaml(tmp_path / "nope.yml")
    with pytest.raises(YamlError):  # safe: no Python objects
        load_yaml("!!python/object/apply:os.system ['true']")
    with pytest.raises(TypeError, match="Path"):
        load_yaml(3)


def test_scenario_hyperparameter_and_sweep_files_use_it(tmp_path, monkeypatch):
    import dahl_gym.yamlio as yamlio
    from dahl_gym.scenarios import load_scenario

    read = []
    original = yamlio.load_yaml
    monkeypatch.setattr(
        yamlio, "load_yaml", lambda source: read.append(Path(source).name) or original(source)
    )
    scenario = tmp_path / "rig.yaml"
    scenario.write_text("name: rig\n")
    load_scenario(scenario)
    assert read == ["rig.yaml"]
    agents_hp = pytest.importorskip("agents.hyperparams")
    sweep = pytest.importorskip("agents.sweep")
    monkeypatch.setattr(agents_hp, "load_yaml", yamlio.load_yaml)  # imported by name there
    monkeypatch.setattr(sweep, "load_yaml", yamlio.load_yaml)
    agents_hp.load_hyperparams("sac")
    config = tmp_path / "sweep.yml"
    config.write_text("seeds: [1]\n")
    sweep.load_config(config)
    assert read == ["rig.yaml", "sac.yml", "sweep.yml"]

"""Scenarios: each effect in its documented direction, registry, files, randomized draws, lab."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from dahl_gym.dynamics import mass_matrix
from dahl_gym.params import LUGRE_FIELDS, ArmParams, DahlParams, ParameterError, PlantParams
from dahl_gym.plant import ArmPlant, pack_params
from dahl_gym.rig import Rig
from dahl_gym.scenarios import (
    LAB,
    LAB_MATCHED,
    LAB_SENSING,
    PAPER,
    PARAMETERS,
    RANDOMIZED,
    SCENARIO_DATA,
    SCENARIOS,
    Scenario,
    drift_friction,
    get_scenario,
    load_scenario,
    pack_truth,
    unpack_truth,
)
from dahl_gym.specs import Spec, field_specs, parse_interval

BENCH = ArmParams(coupling=0.0, gravity=0.0)  # decoupled joints, no gravity: motors on the bench


def _bench_plant(values: dict, substeps: int = 4) -> ArmPlant:
    """A plant with the scenario's truth friction on the bench arm."""
    return ArmPlant(
        replace(Scenario().with_values(values).truth_params(), arm=BENCH), substeps=substeps
    )


def _breakaway_torque(
    values: dict, joint: int = 1, slope: float = 0.5, q0=(0.0, 0.0), sign: float = 1.0
) -> float:
    """Torque of a slow ramp when the joint first exceeds 0.05 rad/s (paper Fig. 1 test), Nm."""
    plant = _bench_plant(values)
    plant.reset(q=q0)
    torque = np.zeros((1, 2))
    for k in range(1, 6000):
        torque[0, joint] = sign * slope * k * 1e-3
        plant.step(torque)
        if abs(plant.qdot[0, joint]) > 0.05:
            return abs(torque[0, joint])
    raise AssertionError("never broke away")


def _terminal_velocity(values: dict, torque: float, joint: int = 1, steps: int = 3000) -> float:
    plant = _bench_plant(values)
    tau = np.zeros((1, 2))
    tau[0, joint] = torque
    plant.rollout(np.repeat(tau, steps, axis=0))
    return float(plant.qdot[0, joint])


# --- each truth-plant effect, in its documented direction ------------------------------
def test_stribeck_raises_the_breakaway_torque_in_a_ramp_test():
    fc = DahlParams().coulomb[1]
    plain = _breakaway_torque({})
    stribeck = _breakaway_torque(
        {"friction.static_ratio": (1.5, 1.5), "friction.stribeck_velocity": (0.05, 0.05)}
    )
    assert plain == pytest.approx(fc, rel=0.1)
    assert stribeck > 1.3 * plain
    assert stribeck == pytest.approx(1.5 * fc, rel=0.1)


def test_stribeck_leaves_fast_sliding_at_the_coulomb_level():
    plain = _terminal_velocity({}, 1.5)
    stribeck = _terminal_velocity(
        {"friction.static_ratio": (1.5, 1.5), "friction.stribeck_velocity": (0.05, 0.05)}, 1.5
    )
    assert stribeck == pytest.approx(plain, rel=1e-3)


def test_bristle_damping_damps_the_presliding_oscillation():
    def ringing(values):
        plant = _bench_plant({"mismatch.viscous": (-1.0, -1.0), **values}, substeps=16)
        _, qdot, _ = plant.rollout(np.tile([0.0, 0.005], (300, 1)))
        return np.abs(qdot[150:, 0, 1]).max()

    assert ringing({"friction.bristle_damping": (0.0, 1.0)}) < 0.2 * ringing({})


def test_coulomb_asymmetry_lowers_the_negative_level():
    values = {"friction.coulomb_asymmetry": (0.0, 0.2)}
    forward = _terminal_velocity(values, 1.5)
    backward = _terminal_velocity(values, -1.5)
    fc, fv = DahlParams().coulomb[1], DahlParams().viscous[1]
    assert forward == pytest.approx((1.5 - 1.2 * fc) / fv, rel=1e-3)
    assert -backward == pytest.approx((1.5 - 0.8 * fc) / fv, rel=1e-3)


def test_position_dependent_friction_is_higher_where_the_sine_is_positive():
    values = {"friction.position_amplitude": (0.0, 0.3), "friction.position_periods": (1, 4)}
    high = _breakaway_torque(values, q0=(0.0, math.pi / 8))  # sin(4 q) = 1
    low = _breakaway_torque(values, q0=(0.0, -math.pi / 8))  # sin(4 q) = -1
    fc = DahlParams().coulomb[1]
    assert high == pytest.approx(1.3 * fc, rel=0.1)
    assert low == pytest.approx(0.7 * fc, rel=0.1)


def test_ripple_opposes_the_motor_where_the_sine_is_positive(frictionless):
    values = {"ripple.amplitude": (0.0, 0.1), "ripple.periods": (1, 8)}
    truth = Scenario().with_values(values).truth_params()
    plant = ArmPlant(replace(truth, arm=BENCH, friction=frictionless.friction))
    plant.reset(
        q=[0.0, math.pi / 16]
    )  # sin(8 q) = 1: the ripple torque is +0.1 Nm against the motor
    plant.rollout(np.zeros((10, 2)))
    expected = np.linalg.inv(mass_matrix(plant.q, BENCH)[0]) @ [0.0, -0.1] * 0.01  # 10 ms of it
    np.testing.assert_allclose(plant.qdot[0], expected, rtol=0.02)


@pytest.mark.parametrize(
    "key, attribute",
    [
        ("inertia_11", "inertia_11"),
        ("inertia_22", "inertia_22"),
        ("coupling", "coupling"),
        ("gravity_moment_1", "gravity_moment_1"),
        ("gravity_moment_2", "gravity_moment_2"),
    ],
)
def test_arm_mismatch_scales_the_truth_term(key, attribute):
    truth = Scenario().with_values({f"mismatch.{key}": 0.2}).truth_params().arm
    assert getattr(truth, attribute) == pytest.approx(
        1.2 * getattr(ArmParams(), attribute), rel=1e-15
    )
    others = [
        f
        for f in ("inertia_11", "inertia_22", "coupling", "gravity_moment_1", "gravity_moment_2")
        if f != attribute
    ]
    assert all(getattr(truth, f) == getattr(ArmParams(), f) for f in others)


def test_payload_uses_with_payload_and_raises_the_gravity_torque():
    truth = Scenario().with_values({"mismatch.payload": 0.5}).truth_params()
    assert truth.arm == ArmParams().with_payload(0.5)
    from dahl_gym.dynamics import gravity_torque

    q = np.array([[0.4, 0.3]])
    assert np.all(gravity_torque(q, truth.arm) > gravity_torque(q, ArmParams()))


def test_inertia_mismatch_slows_the_response_to_a_torque(frictionless):
    def speed(error):
        truth = Scenario().with_values({"mismatch.inertia_22": error}).truth_params()
        arm = replace(truth.arm, coupling=0.0, gravity=0.0)
        plant = ArmPlant(replace(truth, arm=arm, friction=frictionless.friction))
        plant.rollout(np.tile([0.0, 0.1], (10, 1)))
        expected = np.linalg.inv(mass_matrix(plant.q, arm)[0])[1, 1] * 0.1 * 0.01
        assert plant.qdot[0, 1] == pytest.approx(expected, rel=1e-6)
        return plant.qdot[0, 1]

    assert speed(0.25) < speed(0.0) / 1.2


def test_friction_mismatch_changes_stiffness_level_and_slope():
    fc, fv = DahlParams().coulomb[1], DahlParams().viscous[1]
    assert _terminal_velocity({"mismatch.coulomb": (0.0, 0.2)}, 1.5) == pytest.approx(
        (1.5 - 1.2 * fc) / fv, rel=1e-3
    )
    assert _terminal_velocity({"mismatch.viscous": (0.0, 0.5)}, 1.5) == pytest.approx(
        (1.5 - fc) / (1.5 * fv), rel=1e-3
    )
    # presliding: a torque ramped slowly to 1 % of fc deflects the joint by tau / sigma0
    plant = _bench_plant({"mismatch.sigma0": (0.0, -0.4)})
    tau = 0.01 * fc
    plant.rollout(np.linspace(0.0, 1.0, 2000)[:, None] * np.array([0.0, tau]))
    assert tau / plant.q[0, 1] == pytest.approx(0.6 * DahlParams().sigma0[1], rel=0.02)


# --- every effect off, packing, registry ------------------------------------------
def test_every_parameter_is_inert_at_its_default():
    assert Scenario().parameters() == PAPER.parameters()
    np.testing.assert_array_equal(
        pack_params(PAPER.truth_params())[0], pack_params(PlantParams())[0]
    )
    np.testing.assert_array_equal(
        pack_params(PAPER.truth_params())[1], pack_params(PlantParams())[1]
    )
    np.testing.assert_array_equal(pack_truth(PAPER.values(2))[1][0], PlantParams().friction_array())


def test_the_packed_layout_names_each_column_once_in_the_constants_order():
    from dahl_gym import params

    for fields, prefix, size in ((params.ARM_FIELDS, "ARM_", params.ARM_SIZE),
                                 (params.FRICTION_FIELDS, "FRICTION_", params.FRICTION_SIZE)):  # fmt: skip
        columns = {v: k for k, v in vars(params).items()
                   if k.startswith(prefix) and isinstance(v, int) and not k.endswith("_SIZE")}  # fmt: skip
        assert len(fields) == len(set(fields)) == len(columns) == size
    assert params.ARM_FIELDS[params.ARM_G] == "gravity"
    assert params.FRICTION_FIELDS[params.FRICTION_SIGMA1] == "bristle_damping"
    assert params.FRICTION_FIELDS[params.FRICTION_COULOMB_NEG] == "coulomb_negative"
    row = PlantParams(coulomb_negative=(0.5, 0.25), ripple_periods=(3.0, 4.0))
    back = PlantParams.from_packed(row.arm.as_array(), row.friction_array(), (0.26, 0.26))
    assert back == row


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorised_packing_equals_the_dataclass_route(seed):
    draws = RANDOMIZED.sample(np.random.default_rng(seed), num_envs=3)
    arm, fric = pack_truth(draws)
    for i in range(3):
        row = {k: (tuple(v[i].tolist()) if v.ndim == 2 else v[i]) for k, v in draws.items()}
        scenario = LAB.with_values(row)
        # the dataclass route, written out: ModelMismatch.apply (with_payload), then the sections
        truth_arm, dahl = scenario.mismatch.apply(ArmParams(), DahlParams())
        f, asymmetry = scenario.friction, scenario.friction.coulomb_asymmetry
        expected = PlantParams(
            arm=truth_arm,
            friction=replace(
                dahl, coulomb=tuple(c * (1.0 + a) for c, a in zip(dahl.coulomb, asymmetry))
            ),
            coulomb_negative=tuple(c * (1.0 - a) for c, a in zip(dahl.coulomb, asymmetry)),
            static_ratio=f.static_ratio,
            stribeck_velocity=f.stribeck_velocity,
            bristle_damping=f.bristle_damping,
            position_amplitude=f.position_amplitude,
            position_periods=f.position_periods,
            position_phase=f.position_phase,
            ripple_amplitude=scenario.ripple.amplitude,
            ripple_periods=scenario.ripple.periods,
        )
        np.testing.assert_array_equal(arm[i], truth_arm.as_array())
        np.testing.assert_array_equal(fric[i], expected.friction_array())
        assert unpack_truth(arm[i], fric[i]) == expected
        assert scenario.truth_params() == expected


@pytest.mark.parametrize("name", list(SCENARIOS))
@pytest.mark.parametrize("time", [0.0, 0.7, 45.0])
def test_truth_params_are_the_packed_arrays_read_back(name, time):
    """One route: Scenario.truth_params = pack_truth, drift at ``time``, unpack_truth."""
    scenario = get_scenario(name)
    values = scenario.values(1)
    arm, fric = pack_truth(values)
    truth = scenario.truth_params(time)
    np.testing.assert_array_equal(
        pack_params(unpack_truth(arm[0], fric[0]))[0][0], arm[0]
    )  # round trip
    np.testing.assert_array_equal(pack_params(unpack_truth(arm[0], fric[0]))[1][0], fric[0])
    np.testing.assert_array_equal(
        pack_params(truth)[1][0], drift_friction(fric, values, np.array([time]))[0]
    )
    # the warm-up law, written out (docs/scenarios.md)
    grow = 1.0 - math.exp(-time / scenario.friction.drift_time_constant)
    base = scenario.truth_params(0.0)
    factor = 1.0 + np.array(scenario.friction.drift_coulomb) * grow
    np.testing.assert_allclose(
        truth.friction.coulomb, np.array(base.friction.coulomb) * factor, rtol=1e-14
    )
    np.testing.assert_allclose(
        truth.coulomb_negative, np.array(base.coulomb_negative) * factor, rtol=1e-14
    )
    viscous = np.array(base.friction.viscous) * (
        1.0 + np.array(scenario.friction.drift_viscous) * grow
    )
    np.testing.assert_allclose(truth.friction.viscous, viscous, rtol=1e-14)


@pytest.mark.parametrize("name", list(LUGRE_FIELDS))
def test_plant_params_and_the_sections_share_one_validation(name):
    """Each LuGre term of PlantParams is checked by the Spec of its scenario field."""
    section, key = LUGRE_FIELDS[name]
    spec = field_specs(section)[key]
    bad = []
    if math.isfinite(spec.low):
        bad.append(spec.low if spec.low_strict else spec.low - 1.0)
    if math.isfinite(spec.high):
        bad.append(spec.high if spec.high_strict else spec.high + 1.0)
    if spec.is_integer:
        bad.append(spec.low + 0.5)
    bad.append(math.nan)
    for value in bad:
        with pytest.raises(ParameterError) as in_section:
            section(**{key: (value, value)})
        with pytest.raises(ParameterError) as in_plant:
            PlantParams(**{name: (value, value)})
        # the same check: the same message after the key
        assert str(in_plant.value).split(": ", 1)[1] == str(in_section.value).split(": ", 1)[1]
    good = getattr(section(), key)
    assert getattr(PlantParams(**{name: good}), name) == tuple(float(v) for v in good)


def test_registry_and_unknown_names():
    assert list(SCENARIOS) == ["paper", "lab", "randomized", "lab-matched", "lab-sensing"]
    assert get_scenario("lab") is LAB and get_scenario("lab-matched") is LAB_MATCHED
    assert get_scenario("lab-sensing") is LAB_SENSING
    with pytest.raises(
        ParameterError, match="valid names: paper, lab, randomized, lab-matched, lab-sensing"
    ):
        get_scenario("labb")


def test_randomized_covers_every_effect_with_ranges_containing_lab():
    ranges = RANDOMIZED.ranges
    randomizable = [k for k, s in PARAMETERS.items() if s.randomizable]
    assert sorted(ranges) == sorted(randomizable)
    for key, r in ranges.items():
        assert r.contains(LAB.parameters()[key]), key
    fixed = {k: v for k, v in LAB.parameters().items() if k not in ranges}
    assert fixed == {k: v for k, v in RANDOMIZED.parameters().items() if k not in ranges}


@pytest.mark.parametrize("rig", ["rig-a", "rig-b"])
def test_own_rigs_lie_inside_the_randomized_ranges_with_their_own_values(rig):
    """rig-a and rig-b (docs/scenarios.md): loadable by path, every randomizable value
    inside randomized's range, and every friction and rigid-body value unlike lab's."""
    scenario = get_scenario(SCENARIO_DATA / f"{rig}.yaml")
    assert scenario.name == rig
    values = scenario.parameters()
    for key, r in RANDOMIZED.ranges.items():
        assert r.contains(values[key]), key
    for key in PARAMETERS:
        if key.split(".")[0] in ("friction", "ripple", "mismatch"):
            assert values[key] != LAB.parameters()[key], key


def test_seeded_randomized_draws_are_reproducible_and_seeds_differ():
    def draws(seed):
        rig = Rig("randomized", num_envs=4)
        rig.reset(seed=np.random.default_rng(seed))
        return {k: v.copy() for k, v in rig.values.items()}

    a, b, c = draws(11), draws(11), draws(12)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert any(not np.array_equal(a[k], c[k]) for k in PARAMETERS if PARAMETERS[k].randomizable)
    for key, r in RANDOMIZED.ranges.items():
        for row in a[key]:
            assert r.contains(row), key


# --- files ------------------------------------------------------------------------
# lab and randomized as they were defined in Python before they shipped as YAML
# (scenarios.py at 76f6445): the shipped files must load to these, value and type alike.
LAB_BEFORE_YAML = {
    "name": "lab",
    "description": "A direct-drive rig that is not the model: LuGre friction with a Stribeck peak, asymmetric and "
    "position-dependent Coulomb levels and a warm-up drift, motor cogging, few-percent rigid-body errors, a 50 g tip "
    "payload and misidentified friction, 655360-count encoders with backward-difference velocity, 15/4 Nm amplifiers "
    "with a 16-bit DAC and a one-sample delay.",
    "friction": {
        "static_ratio": [1.3, 1.3], "stribeck_velocity": [0.03, 0.03], "bristle_damping": [2.0, 0.5],
        "coulomb_asymmetry": [0.12, -0.14], "position_amplitude": [0.1, 0.15], "position_periods": [2, 3],
        "position_phase": [0.5, 1.5], "drift_coulomb": [-0.1, -0.1], "drift_viscous": [-0.15, -0.15],
        "drift_time_constant": 30.0,
    },
    "ripple": {"amplitude": [0.24, 0.04], "periods": [32, 32]},
    "mismatch": {
        "inertia_11": -0.06, "inertia_22": 0.03, "coupling": 0.05, "gravity_moment_1": 0.05, "gravity_moment_2": -0.03,
        "sigma0": [-0.25, -0.25], "coulomb": [-0.06, 0.3], "viscous": [0.2, -0.15], "payload": 0.05,
    },
    "sensing": {
        "encoder_counts": [655360, 655360], "velocity": "difference", "velocity_filter_time_constant": 0.0,
        "position_noise": [0.0, 0.0], "velocity_noise": [0.0, 0.0],
    },
    "actuation": {"torque_limit": [15.0, 4.0], "dac_bits": 16, "delay": 1},
    "randomize": {},
}  # fmt: skip
RANDOMIZED_BEFORE_YAML = {
    **LAB_BEFORE_YAML,
    "name": "randomized",
    "description": "Per-episode draws of every effect from ranges that contain the lab rig (for robust policies).",
    "randomize": {
        "friction": {
            "static_ratio": [1.0, 1.8], "stribeck_velocity": [0.01, 0.2], "bristle_damping": [[0.0, 15.0], [0.0, 3.0]],
            "coulomb_asymmetry": [-0.2, 0.2], "position_amplitude": [0.0, 0.25], "position_periods": [1, 4],
            "position_phase": [0.0, 2 * math.pi], "drift_coulomb": [-0.25, 0.05], "drift_viscous": [-0.3, 0.05],
            "drift_time_constant": [5.0, 120.0],
        },
        "ripple": {"amplitude": [[0.0, 0.4], [0.0, 0.1]], "periods": [8, 64]},
        "mismatch": {
            "inertia_11": [-0.15, 0.15], "inertia_22": [-0.15, 0.15], "coupling": [-0.2, 0.2],
            "gravity_moment_1": [-0.1, 0.1], "gravity_moment_2": [-0.15, 0.15], "sigma0": [-0.5, 0.5],
            "coulomb": [-0.3, 0.4], "viscous": [-0.3, 0.3], "payload": [0.0, 0.2],
        },
        "sensing": {
            "encoder_counts": [65536, 1048576], "velocity_filter_time_constant": [0.0, 0.002],
            "position_noise": [0.0, 2e-05], "velocity_noise": [0.0, 0.01],
        },
        "actuation": {"torque_limit": [[13.5, 16.5], [3.6, 4.4]], "dac_bits": [12, 16], "delay": [0, 1]},
    },
}  # fmt: skip


@pytest.mark.parametrize(
    "scenario, before",
    [(LAB, LAB_BEFORE_YAML), (RANDOMIZED, RANDOMIZED_BEFORE_YAML)],
    ids=["lab", "randomized"],
)
def test_shipped_scenario_files_equal_the_former_python_definitions(scenario, before):
    assert json.dumps(scenario.to_dict()) == json.dumps(
        before
    )  # same values, same types, same order
    assert load_scenario(SCENARIO_DATA / f"{scenario.name}.yaml") == scenario  # the users' loader
    assert Scenario.from_dict(before) == scenario


def test_shipped_scenario_files_are_package_data():
    import fnmatch
    import tomllib
    from pathlib import Path

    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["dahl_gym"]
    package = SCENARIO_DATA.parents[1]
    for path in SCENARIO_DATA.iterdir():
        relative = path.relative_to(package).as_posix()
        assert any(fnmatch.fnmatch(relative, p) for p in patterns), relative
    assert sorted(p.stem for p in SCENARIO_DATA.glob("*.yaml")) == [
        "lab",
        "randomized",
        "rig-a",
        "rig-b",
        "rig-c",
        "rig-d",
        "rig-e",
        "rig-f",
        "rig-g",
        "rig-h",
        "rig-i",
    ]


def test_lab_matched_is_lab_with_the_models_friction():
    expected = {
        **LAB_BEFORE_YAML,
        "name": "lab-matched",
        "description": "lab with the model's friction",
        "friction": PAPER.to_dict()["friction"],
        "mismatch": {
            **LAB_BEFORE_YAML["mismatch"],
            "sigma0": [0.0, 0.0],
            "coulomb": [0.0, 0.0],
            "viscous": [0.0, 0.0],
        },
    }
    assert json.dumps(LAB_MATCHED.to_dict()) == json.dumps(expected)
    # the truth plant: the model's Dahl friction on lab's arm, with lab's cogging (not friction)
    model_friction = PlantParams(
        arm=LAB.truth_params().arm,
        ripple_amplitude=LAB.ripple.amplitude,
        ripple_periods=LAB.ripple.periods,
    )
    np.testing.assert_array_equal(
        LAB_MATCHED.truth_params().friction_array(), model_friction.friction_array()
    )
    assert LAB_MATCHED.truth_params().arm == LAB.truth_params().arm


YAML_FILE = """
name: heavy-lab
description: lab with a payload
base: lab
mismatch:
  payload: 0.5
friction:
  static_ratio: 1.2
sensing:
  velocity_filter_time_constant: 1e-3
randomize:
  mismatch:
    payload: [0.0, 1.0]
  friction:
    coulomb_asymmetry: [[-0.1, 0.1], [-0.2, 0.0]]
"""

TOML_FILE = """
name = "toml-rig"
[actuation]
torque_limit = [10.0, 3.0]
dac_bits = 12
[sensing]
encoder_counts = 65536
velocity = "difference"
"""


def test_yaml_file_with_base_overrides_and_ranges(tmp_path):
    path = tmp_path / "heavy.yaml"
    path.write_text(YAML_FILE)
    s = load_scenario(path)
    assert s.name == "heavy-lab" and s.mismatch.payload == 0.5
    assert (
        s.friction.static_ratio == (1.2, 1.2)
        and s.friction.position_amplitude == LAB.friction.position_amplitude
    )
    assert s.sensing.velocity_filter_time_constant == 1e-3  # YAML 1.1 would read a string
    assert s.ranges["mismatch.payload"].high == 1.0
    assert s.ranges["friction.coulomb_asymmetry"].low == (-0.1, -0.2)
    assert s.randomized and get_scenario(str(path)) == s


def test_a_file_section_is_checked_together_with_its_base(tmp_path):
    path = tmp_path / "coarse.yaml"
    path.write_text(
        "base: lab\nactuation:\n  dac_bits: 10\n"
    )  # the DAC range comes from lab's torque_limit
    s = load_scenario(path)
    assert s.actuation == replace(LAB.actuation, dac_bits=10) and s.name == "coarse"


def test_toml_file(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(TOML_FILE)
    s = get_scenario(path)
    assert (
        s.name == "toml-rig"
        and s.actuation.torque_limit == (10.0, 3.0)
        and s.actuation.dac_bits == 12
    )
    assert s.sensing.encoder_counts == (65536, 65536) and s.friction == PAPER.friction


@pytest.mark.parametrize("scenario", list(SCENARIOS.values()), ids=list(SCENARIOS))
def test_to_dict_round_trips_through_yaml_and_json(tmp_path, scenario):
    import yaml

    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(scenario.to_dict()))
    assert load_scenario(path) == scenario
    assert Scenario.from_dict(json.loads(json.dumps(scenario.to_dict()))) == scenario


@pytest.mark.parametrize(
    "text, message",
    [
        ("frictoin: {}\n", "frictoin: unknown key; valid top-level keys"),
        (
            "friction:\n  static_ration: 1.2\n",
            "friction.static_ration: unknown key; valid keys: static_ratio",
        ),
        ("friction:\n  static_ratio: 0.5\n", "friction.static_ratio: must be >= 1"),
        ("friction:\n  static_ratio: fast\n", "friction.static_ratio: expected a number or a pair"),
        ("friction:\n  static_ratio: [1, 2, 3]\n", "friction.static_ratio: expected 2 entries"),
        ("friction:\n  position_periods: 1.5\n", "friction.position_periods: expected an integer"),
        ("sensing:\n  velocity: fancy\n", "sensing.velocity: must be one of 'ideal', 'difference'"),
        ("sensing:\n  encoder_counts: -5\n", "sensing.encoder_counts: must be in [0"),
        ("actuation:\n  delay: 2\n", "actuation.delay: must be in [0, 1]"),
        ("actuation:\n  dac_bits: 16\n", "actuation.dac_bits: a DAC needs actuation.torque_limit"),
        ("mismatch:\n  payload: true\n", "mismatch.payload: expected a number"),
        ("mismatch: 3\n", "mismatch: expected a mapping"),
        (
            "mismatch:\n  inertia_11: -0.9\n  inertia_22: 1.0\n  coupling: 0.5\n",
            "not positive definite",
        ),
        (
            "base: nowhere\n",
            "base: must be one of paper, lab, randomized, lab-matched, lab-sensing",
        ),
        (
            "randomize:\n  friction:\n    static_ratio: [1.5, 1.2]\n",
            "randomize.friction.static_ratio: low",
        ),
        (
            "randomize:\n  friction:\n    static_ratio: [0.5, 1.2]\n",
            "randomize.friction.static_ratio (low): must be >= 1",
        ),
        (
            "randomize:\n  sensing:\n    velocity: [0, 1]\n",
            "randomize.sensing.velocity: this parameter cannot be randomized",
        ),
        ("randomize:\n  sensing:\n    colour: [0, 1]\n", "randomize.sensing.colour: unknown key"),
        ("randomize:\n  sensors: {}\n", "randomize.sensors: unknown section"),
        ("- 1\n- 2\n", "a scenario must be a mapping"),
        ("friction: [\n", "could not parse YAML"),
        ("", "empty scenario file"),
    ],
)
def test_bad_yaml_files_are_clear_errors_naming_the_key(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ParameterError) as exc:
        load_scenario(path)
    assert message in str(exc.value) and str(path) in str(exc.value)


@pytest.mark.parametrize(
    "name, text, message",
    [
        (
            "bad.toml",
            "[friction]\nstatic_ratio = 'x'\n",
            "friction.static_ratio: expected a number",
        ),
        ("bad.toml", "[friction\n", "could not parse TOML"),
        ("missing.yaml", None, "no such scenario file"),
    ],
)
def test_bad_toml_and_missing_files(tmp_path, name, text, message):
    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    with pytest.raises(ParameterError, match=message):
        get_scenario(path)


def test_python_api_errors_name_the_key():
    with pytest.raises(ParameterError, match="friction.bristle_damping: must be in \\[0, 100\\]"):
        LAB.with_values({"friction.bristle_damping": -1.0})
    with pytest.raises(ParameterError, match="friction.nope: unknown parameter"):
        LAB.with_values({"friction.nope": 1.0})
    with pytest.raises(ParameterError, match="randomize.mismatch.payload"):
        Scenario(randomize={"mismatch.payload": (0.0,)})


# --- the lab scenario and reproduce --------------------------------------------------
@pytest.fixture(scope="module")
def lab_comparison():
    from baselines.compare import compare_baselines

    return compare_baselines("lab")


def test_lab_keeps_dahl_ahead_of_static_in_both_structures(lab_comparison):
    assert lab_comparison.improvement("id") > 0
    assert lab_comparison.improvement("pd") > 0


def test_lab_peaks_are_within_a_factor_of_two_of_the_papers_hardware(lab_comparison):
    from baselines.compare import PAPER_PEAKS_DEG_S

    for name, paper in PAPER_PEAKS_DEG_S.items():
        ratio = np.array(lab_comparison.peaks(name)) / np.array(paper)
        assert np.all((ratio > 0.5) & (ratio < 2.0)), (name, ratio)


def test_controllers_only_see_the_measurement(lab_comparison):
    trial = lab_comparison.trials["pd-dahl"]
    resolution = 2 * np.pi / np.array(LAB.sensing.encoder_counts)
    counts = trial.q_measured / resolution
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert not np.array_equal(trial.qdot_measured, trial.qdot)
    np.testing.assert_allclose(
        trial.velocity_error, trial.w_d - trial.qdot
    )  # L2_T on the true velocity
    assert np.all(np.abs(trial.torque) <= np.array(LAB.actuation.torque_limit))


@pytest.mark.parametrize("scenario", [LAB, LAB_MATCHED], ids=["lab", "lab-matched"])
def test_reproduce_records_the_scenario(tmp_path, capsys, scenario):
    from dahl_gym_cli import main

    assert main(["reproduce", "--scenario", scenario.name, "--out", str(tmp_path)]) == 0
    assert f"Scenario: {scenario.name}\n" in capsys.readouterr().out
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["scenario"] == scenario.name
    assert Scenario.from_dict(results["scenario_parameters"]) == scenario
    assert results["truth_plant"]["arm"]["inertia_11"] == scenario.truth_params().arm.inertia_11


def test_reproduce_with_a_scenario_file(tmp_path, capsys):
    from dahl_gym_cli import main

    path = tmp_path / "rig.toml"
    path.write_text(TOML_FILE)
    out = tmp_path / "out"
    assert main(["reproduce", "--scenario", str(path), "--out", str(out)]) == 0
    assert "Scenario: toml-rig" in capsys.readouterr().out
    assert (
        json.loads((out / "results.json").read_text())["scenario_parameters"]["actuation"][
            "dac_bits"
        ]
        == 12
    )


@pytest.mark.parametrize(
    "scenario, message",
    [("nope", "unknown scenario 'nope'"), ("BAD_FILE", "friction.static_ratio")],
)
def test_reproduce_bad_scenario_exit_2_and_writes_nothing(tmp_path, capsys, scenario, message):
    from dahl_gym_cli import main

    if scenario == "BAD_FILE":
        scenario = str(tmp_path / "bad.yaml")
        (tmp_path / "bad.yaml").write_text("friction:\n  static_ratio: 0.1\n")
    out = tmp_path / "out"
    assert main(["reproduce", "--scenario", scenario, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert message in captured.err and captured.out == ""
    assert not out.exists()


def _lab_criteria(scenario, substeps=None):
    """(worst peak factor vs the paper's hardware, ID Dahl gain %, PD+ Dahl gain %)."""
    from baselines.compare import PAPER_PEAKS_DEG_S, compare_baselines

    r = (
        compare_baselines(scenario)
        if substeps is None
        else compare_baselines(scenario, substeps=substeps)
    )
    ratios = np.concatenate(
        [np.array(r.peaks(n)) / np.array(p) for n, p in PAPER_PEAKS_DEG_S.items()]
    )
    return max(ratios.max(), 1 / ratios.min()), r.improvement("id"), r.improvement("pd")


@pytest.mark.slow
def test_lab_calibration_is_robust_to_each_effect_and_the_step():
    """docs/scenarios.md: any one lab effect scaled by 0.75 or 1.25, or 8 sub-steps, keeps the criteria."""
    inert = PAPER.parameters()

    def scaled(key, f):  # the effect's deviation from its inert default, times f
        v, v0 = np.asarray(LAB.parameters()[key], float), np.asarray(inert[key], float)
        new = v0 + f * (v - v0)
        return tuple(new.tolist()) if new.ndim else float(new)

    keys = [
        k
        for k in PARAMETERS
        if PARAMETERS[k].kind in ("float", "pair") and LAB.parameters()[k] != inert[k]
    ]
    variants = [LAB.with_values({key: scaled(key, f)}) for key in keys for f in (0.75, 1.25)]
    results = [_lab_criteria(s) for s in variants] + [_lab_criteria(LAB, substeps=8)]
    for worst, gain_id, gain_pd in results:
        assert worst < 2 and gain_id > 0 and gain_pd > 0


def test_draws_cover_their_ranges_integers_included():
    draws = RANDOMIZED.sample(np.random.default_rng(0), num_envs=4000)
    assert set(np.unique(draws["actuation.delay"])) == {0, 1}
    assert set(np.unique(draws["friction.position_periods"])) == {1, 2, 3, 4}
    counts = draws["sensing.encoder_counts"]
    assert counts.min() >= 65536 and counts.max() <= 1048576
    assert np.median(counts) == pytest.approx(np.sqrt(65536 * 1048576), rel=0.1)  # log-uniform
    payload = draws["mismatch.payload"]
    assert 0 <= payload.min() < 0.01 and 0.19 < payload.max() <= 0.2


def test_lab_sensing_is_the_model_plant_with_labs_sensing_and_actuation():
    """lab-sensing: the paper plant (no friction effect, mismatch, ripple, payload, drift)
    with lab's encoders, differenced velocity, DAC, limits and delay; pd-dahl's L2_T on
    the paper trajectory is the floor no friction compensation can remove (~0.0106)."""
    from baselines import make_controller
    from dahl_gym.runner import run_trial

    s = get_scenario("lab-sensing")
    assert s is LAB_SENSING and not s.randomized and s.base_model is None
    assert s.sensing == LAB.sensing and s.actuation == LAB.actuation
    assert s.sensing.encoder_counts == (655360, 655360) and s.sensing.velocity == "difference"
    assert (
        s.actuation.torque_limit == (15.0, 4.0)
        and s.actuation.dac_bits == 16
        and s.actuation.delay == 1
    )
    for section in ("friction", "ripple", "mismatch"):
        assert getattr(s, section) == getattr(PAPER, section)
    np.testing.assert_array_equal(
        s.truth_params().friction_array(), PAPER.truth_params().friction_array()
    )
    assert s.truth_params().arm == PAPER.truth_params().arm
    value = float(run_trial(make_controller("pd-dahl"), "lab-sensing").l2t()[0])
    assert value == pytest.approx(0.0106, rel=0.03)


@pytest.mark.parametrize(
    ("text", "bounds", "printed"),
    [
        ("[0, 1)", (0.0, 1.0, False, True), "in [0, 1)"),
        ("(-1, 10]", (-1.0, 10.0, True, False), "in (-1, 10]"),
        ("(0, inf)", (0.0, math.inf, True, False), "> 0"),
        ("[-inf, 5]", (-math.inf, 5.0, False, False), "<= 5"),
    ],
)
def test_a_fields_interval_is_declared_as_spec_prints_it(text, bounds, printed):
    limits = parse_interval(text)
    assert (limits["low"], limits["high"], limits["low_strict"], limits["high_strict"]) == bounds
    assert Spec("float", "s", "x", **limits).interval() == printed


@pytest.mark.parametrize("text", ["0, 1", "[0; 1]", "[0, 1, 2]", "[a, 1]", "{0, 1}", ""])
def test_a_malformed_interval_is_refused_by_its_text(text):
    with pytest.raises(ValueError, match="not an interval like"):
        parse_interval(text)

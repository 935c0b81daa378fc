import numpy as np
import pytest

from baselines import CONTROLLERS, MEASUREMENT_FIELDS, make_controller
from baselines.compare import compare_baselines
from dahl_gym.plant import DEFAULT_SUBSTEPS
from dahl_gym.rollout import run_trial


@pytest.fixture(scope="module")
def paper_comparison():
    return compare_baselines()


def test_registry_names_and_unknown_name():
    assert list(CONTROLLERS) == ["id-static", "id-dahl", "pd-static", "pd-dahl"]
    with pytest.raises(ValueError, match="valid names: id-static, id-dahl, pd-static, pd-dahl"):
        make_controller("pid")
    with pytest.raises(TypeError, match="pd-dahl"):
        make_controller("pd-dahl", not_a_gain=1.0)


def test_paper_gains_are_defaults_and_overridable():
    c = make_controller("id-dahl")
    assert c.gains() == {"kv": [60.0, 60.0], "ki": [900.0, 900.0], "k0": [0.0045, 0.0045]}
    assert make_controller("pd-static").gains()["lam"] == [2.0, 1.25]
    assert make_controller("pd-dahl").gains()["k0"] == [0.0, 0.0]
    assert make_controller("pd-dahl", kv=(6.0, 3.0), k0=0.3).gains()["k0"] == [0.3, 0.3]
    with pytest.raises(ValueError, match="kv"):
        make_controller("id-static", kv=(-1.0, 2.0))


def test_id_dahl_with_paper_gains_bounded_at_1ms_and_beats_id_static(paper_comparison):
    trial = paper_comparison.trials["id-dahl"]
    assert np.all(np.isfinite(trial.torque))
    assert np.max(np.abs(trial.velocity_error)) < 0.01  # rad/s over the whole 10 s
    assert paper_comparison.l2t("id-dahl") < paper_comparison.l2t("id-static")


def test_dahl_beats_static_in_both_structures(paper_comparison):
    assert paper_comparison.improvement("id") > 0
    assert paper_comparison.improvement("pd") > 0


def test_observer_gain_k0_is_used():
    """K0 enters the id-dahl observer: changing it changes the run."""
    a = run_trial(make_controller("id-dahl"), duration=1.0).l2t()[0]
    b = run_trial(make_controller("id-dahl", k0=0.0), duration=1.0).l2t()[0]
    assert a != b


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_batch_rows_equal_single_runs(name):
    single = run_trial(make_controller(name), duration=0.5)
    batch = run_trial(make_controller(name), duration=0.5, num_envs=3)
    for i in range(3):
        np.testing.assert_array_equal(batch.torque[:, i], single.torque[:, 0])


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_predict_matches_step_and_resets_rows(name):
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(2, len(MEASUREMENT_FIELDS)))
    a, b = make_controller(name), make_controller(name)
    b.reset(2)
    for _ in range(5):
        tau, state = a.predict(obs)
        assert state is None
        np.testing.assert_array_equal(tau, b.step(obs[:, 0:2], obs[:, 2:4], obs[:, 4:6], obs[:, 6:8]))
    # a row reset by episode_start equals a fresh controller's first output
    fresh = make_controller(name)
    first, _ = fresh.predict(obs[:1])
    tau, _ = a.predict(obs, episode_start=np.array([True, False]))
    np.testing.assert_array_equal(tau[0], first[0])
    with pytest.raises(ValueError, match="observation must have shape"):
        a.predict(np.zeros((2, 5)))


def test_controller_rejects_wrong_rows_and_nan():
    c = make_controller("pd-dahl")
    c.reset(2)
    with pytest.raises(ValueError, match="rows"):
        c.step(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="NaN"):
        c.step(np.full((2, 2), np.nan), np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)))


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_convergence_study_default_substeps(name):
    """docs/physics.md: L2_T at the default sub-step count is within 0.5 % of a 16x finer run."""
    coarse = run_trial(make_controller(name), substeps=DEFAULT_SUBSTEPS).l2t()[0]
    fine = run_trial(make_controller(name), substeps=16 * DEFAULT_SUBSTEPS).l2t()[0]
    assert abs(coarse / fine - 1) < 0.005


def test_baselines_do_not_read_simulator_internals():
    import ast
    import pathlib

    import baselines

    for path in pathlib.Path(baselines.__file__).parent.glob("*.py"):
        if path.name == "compare.py":  # the comparison harness runs the plant by design
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert node.module not in ("dahl_gym.plant", "dahl_gym.rollout"), f"{path.name} imports {node.module}"


# --- the disturbance-observer reference (pd-dahl+dob) -----------------------------------
def test_dob_compensation_leaves_the_model_plant_and_corrects_lab():
    from baselines import DisturbanceCompensated, is_controller_name

    assert is_controller_name("pd-dahl+dob") and not is_controller_name("pid+dob")
    c = make_controller("pd-dahl+dob", kv=(6.0, 3.0), dob_gain=0.5)
    assert isinstance(c, DisturbanceCompensated) and c.name == "pd-dahl+dob" and c.gains()["dob_gain"] == [0.5]
    assert c.base.gains()["kv"] == [6.0, 3.0]
    with pytest.raises(ValueError, match=r"\+dob"):
        make_controller("pid+dob")
    with pytest.raises(ValueError, match="gain"):
        DisturbanceCompensated(make_controller("pd-dahl"), gain=-1.0)
    base_paper = run_trial(make_controller("pd-dahl"), "paper", duration=3.0).l2t()[0]
    dob_paper = run_trial(make_controller("pd-dahl+dob"), "paper", duration=3.0).l2t()[0]
    assert abs(dob_paper / base_paper - 1.0) < 0.01  # the plant is the model: nothing to correct
    base_lab = run_trial(make_controller("pd-dahl"), "lab", duration=3.0).l2t()[0]
    dob_lab = run_trial(make_controller("pd-dahl+dob"), "lab", duration=3.0).l2t()[0]
    assert dob_lab < 0.6 * base_lab
    trial = run_trial(make_controller("pd-dahl+dob"), "lab", duration=1.0)
    correction = trial.commanded_torque[:, 0] - run_trial(make_controller("pd-dahl"), "lab", duration=1.0).commanded_torque[:, 0]
    assert np.abs(correction[:10]).max() == 0.0  # held from sample 0, where d_hat = 0, for 10 samples
    assert np.abs(correction[10:]).max() > 0.0
    batch = run_trial(make_controller("pd-dahl+dob"), "lab", duration=0.5, num_envs=2)
    np.testing.assert_array_equal(batch.torque[:, 0], batch.torque[:, 1])

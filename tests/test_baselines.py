import gymnasium as gym
import numpy as np
import pytest

from baselines import CONTROLLERS, MEASUREMENT_FIELDS, make_controller
from baselines.compare import compare_baselines
from dahl_gym.plant import DEFAULT_SUBSTEPS, STRIBECK_REFINE
from dahl_gym.rig import Rig
from dahl_gym.runner import run_trial
from dahl_gym.scenarios import SCENARIO_DATA


@pytest.fixture(scope="module")
def paper_comparison():
    return compare_baselines()


def test_registry_names_and_unknown_name():
    assert list(CONTROLLERS) == ["id-static", "id-dahl", "pd-static", "pd-dahl"]
    with pytest.raises(ValueError, match="valid names: id-static, id-dahl, pd-static, pd-dahl"):
        make_controller("pid")
    with pytest.raises(TypeError, match="pd-dahl"):
        make_controller("pd-dahl", not_a_gain=1.0)


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_default_gains_are_the_ones_the_docstring_cites_from_the_paper(name):
    """Code and documentation agree: each ``NAME: ... (paper: a, b)`` in the class docstring
    is that gain's default (the values themselves are checked by the behaviour tests)."""
    import re

    cited = re.findall(
        r"(\w+): [^()]*\(paper: ([-+\d.e]+), ([-+\d.e]+)\)", CONTROLLERS[name].__doc__
    )
    assert {"kv", "ki"} <= {gain for gain, *_ in cited}, cited
    defaults = make_controller(name).gains()
    for gain, first, second in cited:
        assert defaults[gain] == [float(first), float(second)], gain


def test_gain_overrides_and_validation():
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
        np.testing.assert_array_equal(
            tau, b.step(obs[:, 0:2], obs[:, 2:4], obs[:, 4:6], obs[:, 6:8])
        )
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


#: The rigs of the criterion beyond paper (docs/physics.md, "Convergence study"):
#: scenario, seed. rig-a runs in the default suite: it is where one sub-step everywhere
#: misses (id-static -1.2 %); the others are slow.
CONVERGENCE_RIGS = {
    "lab": ("lab", 0),
    "randomized-seed-4": ("randomized", 4),
    "rig-a": (str(SCENARIO_DATA / "rig-a.yaml"), 0),
    "rig-b": (str(SCENARIO_DATA / "rig-b.yaml"), 0),
}


def _rig_l2t(name, rig, substeps, stribeck_refine=STRIBECK_REFINE):
    scenario, seed = CONVERGENCE_RIGS[rig]
    arm = Rig(scenario, substeps=substeps, rng=seed)
    arm.plant.stribeck_refine = stribeck_refine
    return run_trial(make_controller(name), arm, seed=seed).l2t()[0]


@pytest.mark.parametrize("name", list(CONTROLLERS))
@pytest.mark.parametrize(
    "rig",
    [r if r == "rig-a" else pytest.param(r, marks=pytest.mark.slow) for r in CONVERGENCE_RIGS],
)
def test_convergence_criterion_on_every_rig(rig, name):
    """docs/physics.md: on lab, a randomized draw and rig-a/rig-b (their own sensing and
    actuation), L2_T at the default is within 0.5 % of a 16x finer run."""
    coarse = _rig_l2t(name, rig, DEFAULT_SUBSTEPS)
    fine = _rig_l2t(name, rig, 16 * DEFAULT_SUBSTEPS)
    assert abs(coarse / fine - 1) < 0.005


def test_one_substep_everywhere_misses_the_criterion_on_rig_a():
    """Why the default sub-steps in the Stribeck band: without it, rig-a's strong, wide
    Stribeck peak puts id-static's L2_T more than 0.5 % off a 16x finer run."""
    coarse = _rig_l2t("id-static", "rig-a", DEFAULT_SUBSTEPS, stribeck_refine=1)
    fine = _rig_l2t("id-static", "rig-a", 16 * DEFAULT_SUBSTEPS, stribeck_refine=1)
    assert abs(coarse / fine - 1) > 0.005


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
                assert node.module not in ("dahl_gym.plant", "dahl_gym.rollout"), (
                    f"{path.name} imports {node.module}"
                )


# --- the disturbance-observer reference (pd-dahl+dob) -----------------------------------
def test_dob_compensation_leaves_the_model_plant_and_corrects_lab():
    from baselines import DisturbanceCompensated, is_controller_name

    assert is_controller_name("pd-dahl+dob") and not is_controller_name("pid+dob")
    c = make_controller("pd-dahl+dob", kv=(6.0, 3.0), dob_gain=0.5)
    assert (
        isinstance(c, DisturbanceCompensated)
        and c.name == "pd-dahl+dob"
        and c.gains()["dob_gain"] == [0.5]
    )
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
    for dob in (make_controller("pd-dahl+dob"), make_controller("pd-dahl+dob", action_period=10)):
        period = dob.action_period
        trial = run_trial(dob, "lab", duration=1.0)
        correction = (
            trial.commanded_torque[:, 0]
            - run_trial(make_controller("pd-dahl"), "lab", duration=1.0).commanded_torque[:, 0]
        )
        assert (
            np.abs(correction[:period]).max() == 0.0
        )  # held from sample 0, where d_hat = 0, for P samples
        assert np.abs(correction[period]).max() > 0.0
    batch = run_trial(make_controller("pd-dahl+dob"), "lab", duration=0.5, num_envs=2)
    np.testing.assert_array_equal(batch.torque[:, 0], batch.torque[:, 1])


# --- each controller against its equations, per joint and per sample ------------------------
# The four laws written out again in plain numpy from docs/physics.md: the
# model terms from ArmParams' documented formulas, the observers with the exact solution
# of zdot = -a z + u over one period. Each reference keeps its own xi and observer state
# and is fed the measurements the controller got in a closed loop on a rig, so a gain
# taken from the other joint or a state used one sample early or late changes a torque.
class _Model:
    """M(q), C(q, qdot), g(q) of ArmParams (its docstring), and the friction model."""

    def __init__(self, arm, friction):
        self.arm = arm
        self.sigma0, self.fc, self.fv = (
            np.array(v, dtype=float) for v in (friction.sigma0, friction.coulomb, friction.viscous)
        )

    def terms(self, q, qdot):
        a = self.arm
        c2, s2 = np.cos(q[1]), np.sin(q[1])
        m = np.array([[a.inertia_11 + 2 * a.coupling * c2, a.inertia_22 + a.coupling * c2],
                      [a.inertia_22 + a.coupling * c2, a.inertia_22]])  # fmt: skip
        h = -a.coupling * s2
        c = np.array([[h * qdot[1], h * (qdot[0] + qdot[1])], [-h * qdot[0], 0.0]])
        s12 = np.sin(q[0] + q[1])
        g = a.gravity * np.array(
            [a.gravity_moment_1 * np.sin(q[0]) + a.gravity_moment_2 * s12, a.gravity_moment_2 * s12]
        )
        return m, c, g

    def psi(self, qdot):
        return self.sigma0 / self.fc * np.abs(qdot)


def _relax(z, u, a, h):
    """zdot = -a z + u over h with a, u held, per joint (docs/physics.md, fact 1)."""
    small = a * h < 1e-9
    safe = np.where(small, 1.0, a)
    return np.where(small, z + (u - a * z) * h, u / safe + (z - u / safe) * np.exp(-safe * h))


def _reference_law(name, gains, model, h):
    """A per-sample function (w_d, wdot_d, q, qdot) -> torque of the named law, own state."""
    kv, ki = np.array(gains["kv"], dtype=float), np.array(gains["ki"], dtype=float)
    k0 = np.array(gains.get("k0", (0.0, 0.0)), dtype=float)
    lam = np.array(gains["lam"], dtype=float) if "lam" in gains else ki / kv
    state = {"xi": np.zeros(2), "x": np.zeros(2)}  # x: id-dahl's observer state, pd-dahl's zhat

    def law(w_d, wdot_d, q, qdot):
        m, c, g = model.terms(q, qdot)
        e, xi = w_d - qdot, state["xi"]
        friction = model.fv * qdot
        if name.startswith("id-"):
            tau = m @ (wdot_d + kv * e + ki * xi) + c @ qdot + g
            if name == "id-static":  # (26)
                friction = friction + model.fc * np.sign(qdot)
            else:  # (5), (7), (8): advance x with this sample, then zhat = x + K0 w~
                psi = model.psi(qdot)
                state["x"] = _relax(
                    state["x"], qdot - psi * k0 * e + k0 * (kv * e + ki * xi), psi, h
                )
                friction = friction + model.sigma0 * (state["x"] + k0 * e)
        else:
            tau = m @ (wdot_d + lam * e) + c @ (w_d + lam * xi) + g + kv * e + ki * xi
            if name == "pd-static":  # (28)
                friction = friction + model.fc * np.sign(qdot)
            else:  # (17)-(19): advance zhat with this sample, s = w~ + Lambda xi, then use it
                state["x"] = _relax(state["x"], qdot + k0 * (e + lam * xi), model.psi(qdot), h)
                friction = friction + model.sigma0 * state["x"]
        state["xi"] = xi + h * e  # (27), (29): integrated after the torque
        return tau + friction

    return law


_UNEQUAL_GAINS = {  # a different value on each joint for every gain
    "id-static": {"kv": (50.0, 70.0), "ki": (800.0, 1100.0)},
    "id-dahl": {"kv": (50.0, 70.0), "ki": (800.0, 1100.0), "k0": (0.004, 0.0055)},
    "pd-static": {"kv": (6.0, 3.5), "ki": (12.0, 4.0)},
    "pd-dahl": {"kv": (6.0, 3.5), "ki": (12.0, 4.0), "k0": (0.2, 0.5)},
}


def _closed_loop_inputs_and_torques(ctrl, scenario, samples):
    """Run ``ctrl`` on the scenario's rig (the direct-torque env, SI view) for ``samples``
    samples; returns the per-sample measurements (samples, 4, 2) and torques (samples, 2)."""
    from dahl_gym.envs.measurement import MeasurementObservation

    env = MeasurementObservation(gym.make("DahlArmTorque-v0", scenario=scenario, torque_limit=(100.0, 100.0),
                                          velocity_limit=(50.0, 50.0)))  # fmt: skip
    obs, _ = env.reset(seed=7)
    ctrl.reset(1)
    inputs, torques = [], []
    for _ in range(samples):
        sample = obs.reshape(4, 2).copy()
        torque = ctrl.step(*sample[:, None, :])[0]
        inputs.append(sample)
        torques.append(torque)
        obs, _, terminated, truncated, _ = env.step(torque)
        assert not (terminated or truncated)
    env.close()
    return np.array(inputs), np.array(torques)


@pytest.mark.parametrize("scenario", ["paper", "lab"])
@pytest.mark.parametrize("gain_set", ["paper", "unequal"])
@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_controller_torque_follows_its_equations_per_joint_and_sample(name, gain_set, scenario):
    ctrl = make_controller(name, **(_UNEQUAL_GAINS[name] if gain_set == "unequal" else {}))
    gains = ctrl.gains() if gain_set == "paper" else _UNEQUAL_GAINS[name]
    inputs, torques = _closed_loop_inputs_and_torques(ctrl, scenario, samples=800)
    qdot = inputs[:, 3]
    assert np.all(np.any(np.diff(np.sign(qdot), axis=0) != 0, axis=0))  # both joints reverse
    assert np.all(np.abs(inputs[:, 0] - qdot).max(axis=0) > 1e-5)  # a velocity error to feed back
    law = _reference_law(name, gains, _Model(ctrl.arm, ctrl.friction), ctrl.dt)
    expected = np.array([law(*sample) for sample in inputs])
    np.testing.assert_allclose(
        torques, expected, rtol=1e-9, atol=1e-9, err_msg=f"{name} on {scenario}"
    )


def test_pd_default_lambda_is_kv_inverse_ki_per_joint():
    ctrl = make_controller("pd-dahl", kv=(4.0, 8.0), ki=(6.0, 2.0))
    np.testing.assert_array_equal(ctrl.gains()["lam"], [1.5, 0.25])
    assert make_controller("pd-static", kv=(4.0, 8.0), ki=(6.0, 2.0), lam=(3.0, 7.0)).gains()[
        "lam"
    ] == [3.0, 7.0]

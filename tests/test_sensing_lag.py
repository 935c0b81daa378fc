"""The velocity estimate's lag fitted from a log (dahl_gym.identification.sensing_lag) and
the reference-side lag compensation (``velocity_lag``, dahl_gym.residual.ResidualControl)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dahl_gym.scenarios import get_scenario


def _log(scenario, duration=2.0):
    from baselines import make_controller
    from dahl_gym.runner import run_trial

    trial = run_trial(make_controller("pd-dahl"), scenario, duration=duration, seed=3)
    return trial.t, trial.q_measured[:, 0], trial.qdot_measured[:, 0]


@pytest.mark.parametrize("tau", [0.0008, 0.002])
def test_the_fit_recovers_the_rigs_filter_and_its_velocity_noise(tau):
    from dahl_gym.identification.sensing_lag import fit_velocity_lag

    rig = get_scenario("rig-h")
    rig = dataclasses.replace(
        rig, sensing=dataclasses.replace(rig.sensing, velocity_filter_time_constant=tau)
    )
    fit = fit_velocity_lag(*_log(rig))
    assert np.allclose(fit.tau, tau, rtol=0.03), fit
    assert np.allclose(fit.noise, rig.sensing.velocity_noise, rtol=0.1), fit
    assert all(u > n for u, n in zip(fit.unfiltered_noise, fit.noise))


def test_an_unfiltered_velocity_fits_no_lag():
    from dahl_gym.identification.sensing_lag import fit_velocity_lag

    rig = get_scenario("rig-h")
    rig = dataclasses.replace(
        rig, sensing=dataclasses.replace(rig.sensing, velocity_filter_time_constant=0.0)
    )
    fit = fit_velocity_lag(*_log(rig, 1.0))
    assert max(fit.tau) < 3e-4, fit  # the filter would pass > 96 % of a sample's change


def test_bad_logs_are_refused_by_name(tmp_path):
    from dahl_gym.identification.sensing_lag import fit_velocity_lag, fit_velocity_lag_file

    t, q, dq = _log(get_scenario("rig-h"), 0.1)
    with pytest.raises(ValueError, match=r"t \(N,\), q and dq \(N, 2\) expected"):
        fit_velocity_lag(t, q[:, :1], dq)
    dq = dq.copy()
    dq[5, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        fit_velocity_lag(t, q, dq)
    path = tmp_path / "log.csv"
    path.write_text("t,q1,q2,dq1\n0,0,0,0\n")
    with pytest.raises(ValueError, match="missing column"):
        fit_velocity_lag_file(path)


def test_lag_compensation_takes_back_what_the_filter_costs_without_more_chatter():
    from baselines import make_controller
    from dahl_gym.runner import run_trial

    rig = get_scenario("rig-g")  # a 2 ms velocity filter
    tau = (rig.sensing.velocity_filter_time_constant,) * 2

    def trial(lag):
        return run_trial(
            make_controller("pd-dahl+dob", velocity_lag=lag), rig, duration=3.0, seed=1
        )

    plain, comp, none = trial(None), trial(tau), trial((0.0, 0.0))
    assert comp.l2t()[0] < 0.8 * plain.l2t()[0]
    dtau = lambda tr: np.sqrt(np.mean(np.diff(tr.commanded_torque[:, 0, 0]) ** 2))  # noqa: E731
    assert dtau(comp) < 1.1 * dtau(plain)
    # tau = 0 compensates only the backward difference's half sample: part of the way
    assert comp.l2t()[0] < none.l2t()[0] < plain.l2t()[0]
    with pytest.raises(ValueError, match=r"velocity_lag must be two time constants in \[0, 1\] s"):
        make_controller("pd-dahl+dob", velocity_lag=(-1.0, 0.0))


def test_the_tuning_rule_tries_the_fitted_lag_and_keeps_it_where_validation_supports_it():
    from agents.tuning import tune_classical

    rig = get_scenario("rig-g")  # a 2 ms filter
    kw = dict(
        scenario=rig,
        rows=2,
        duration=2.0,
        periods=(2,),
        bandwidths=(140.0,),
        refine=0,
        progress=False,
    )
    tuning = tune_classical(velocity_lag=(0.002, 0.002), **kw)
    lagged = [c for c in tuning.candidates if c["velocity_lag"] is not None]
    assert lagged and len(lagged) < len(tuning.candidates)
    assert tuning.velocity_lag == (0.002, 0.002)
    assert tuning.controller_options()["velocity_lag"] == [0.002, 0.002]
    plain = tune_classical(**kw)
    assert plain.velocity_lag is None and "velocity_lag" not in plain.controller_options()
    assert tuning.validation_l2t < plain.validation_l2t


def test_the_validation_rigs_get_the_fitted_sensing_chain():
    from agents.tune.ranges import SENSING_H, sensing_ranges
    from dahl_gym.identification.sensing_lag import VelocityLag

    block, rows = sensing_ranges(VelocityLag((0.0008, 0.0008), (0.006, 0.003), (0.01, 0.01)))
    assert block["velocity_filter_time_constant"] == pytest.approx(
        [0.0008 * (1 - SENSING_H), 0.0008 * (1 + SENSING_H)]
    )
    assert block["velocity_noise"][1] == pytest.approx(
        [0.003 * (1 - SENSING_H), 0.003 * (1 + SENSING_H)]
    )
    assert [r["rule"] for r in rows] == ["fitted velocity lag"] + ["fitted velocity noise"] * 2
    # an arm slower than randomized's widest filter (2 ms) gets its nearest end
    block, _ = sensing_ranges(VelocityLag((0.005, 0.005), (0.004, 0.004), (0.01, 0.01)))
    assert block["velocity_filter_time_constant"] == [0.002, 0.002]

"""Identification from a lab's own logs (issue 35): the column map, non-uniform time,
several logs fitted together, the friction written from rigid-body logs (never the
paper's), the reflected rotor inertia, the excitation warning, and the real DFKI excerpt."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from baselines import make_controller
from dahl_gym.dynamics import mass_matrix
from dahl_gym.identification import fits, load_model
from dahl_gym.identification.fits import IdentificationError
from dahl_gym.identification.logfile import COLUMN_PRESETS, parse_columns, read_any_log
from dahl_gym.params import ArmParams, DahlParams, PlantParams
from dahl_gym.plant import ArmPlant
from dahl_gym_cli import main

pytest.importorskip("scipy")

DFKI_HEADER = "time,pos_meas1,pos_meas2,vel_meas1,vel_meas2,tau_con1,tau_con2,tau_meas1,tau_meas2"
#: The synthetic arm: DFKI-sized base parameters, an elbow rotor, small friction.
TRUTH = {"inertia_11": 0.135, "inertia_22": 0.0235, "coupling": 0.0333, "gravity_moment_1": 0.349,
         "gravity_moment_2": 0.111, "rotor_inertia_2": 0.0032}  # fmt: skip
FRICTION = {"joint1.coulomb_positive": 0.15, "joint1.coulomb_negative": 0.12, "joint1.viscous": 0.01,
            "joint2.coulomb_positive": 0.10, "joint2.coulomb_negative": 0.13, "joint2.viscous": 0.005}  # fmt: skip
REAL = Path(__file__).resolve().parent.parent / "benchmarks" / "data" / "dfki_double_pendulum"


def _times(duration: float, rng) -> np.ndarray:
    """DFKI's clock: a 3.6 ms first step, then 2 ms with microsecond jitter and a few 3.3 ms steps."""
    steps = np.full(int(duration / 2e-3), 2e-3) + rng.normal(0.0, 3e-7, int(duration / 2e-3))
    steps[0] = 3.6e-3
    steps[rng.choice(np.arange(5, len(steps)), 20, replace=False)] = 3.3e-3
    return np.concatenate([[0.0], np.cumsum(steps)])


def synthetic_log(
    path: Path,
    seed: int,
    amplitude=(0.8, 1.2),
    duration: float = 12.0,
    noise: float = 0.01,
    truth: dict | None = None,
) -> Path:
    """A rigid-body log in DFKI's format of an arm with :data:`TRUTH` (or ``truth``) and
    :data:`FRICTION`: q a sum of sines at the recorded (non-uniform) times, the torque from
    the model (the Coulomb level through the fit's own bristle shape), white noise on it."""
    TRUTH = truth or globals()["TRUTH"]  # noqa: N806 (the module's arm unless told)
    rng = np.random.default_rng(seed)
    t = _times(duration, rng)
    q, qd, qdd = (np.zeros((len(t), 2)) for _ in range(3))
    for j in range(2):
        for _ in range(4):
            a = amplitude[j] * rng.uniform(0.2, 0.4)
            w, ph = 2 * np.pi * rng.uniform(0.2, 1.2), rng.uniform(0, 2 * np.pi)
            q[:, j] += a * np.sin(w * t + ph) - a * np.sin(ph)
            qd[:, j] += a * w * np.cos(w * t + ph)
            qdd[:, j] -= a * w * w * np.sin(w * t + ph)
    tau = fits.regressor(q, qd, qdd) @ np.array([TRUTH[k] for k in fits.RIGID_NAMES])
    tau[:, 1] += TRUTH["rotor_inertia_2"] * qdd[:, 1]
    for j in range(2):
        s = (
            fits.bristle_path(q[:, j], 1.0 / fits.ASSUMED_DEFLECTION[j], 1.0, 1.0)
            / fits.ASSUMED_DEFLECTION[j]
        )
        p = f"joint{j + 1}."
        tau[:, j] += (FRICTION[p + "coulomb_positive"] * np.maximum(s, 0) + FRICTION[p + "coulomb_negative"] * np.minimum(s, 0)
                      + FRICTION[p + "viscous"] * qd[:, j])  # fmt: skip
    measured = tau + rng.normal(0.0, noise, tau.shape)
    rows = np.column_stack([t, q, qd, tau, measured])
    path.write_text(
        DFKI_HEADER + "\n" + "\n".join(",".join(f"{v:.12g}" for v in r) for r in rows) + "\n"
    )
    return path


def test_column_map_presets_and_errors(tmp_path):
    assert parse_columns("dfki") == {
        "t": "time",
        "q1": "pos_meas1",
        "q2": "pos_meas2",
        "tau1": "tau_meas1",
        "tau2": "tau_meas2",
    }
    assert parse_columns("t=time, q1=a,q2=b,tau1=c,tau2=d")["q1"] == "a"
    assert set(COLUMN_PRESETS) >= {"dfki", "dfki-con", "dfki-short"}
    for bad, message in (
        ("q3=x", "unknown name 'q3'"),
        ("t", "is not NAME=COLUMN"),
        ("t=a,t=b", "t given twice"),
    ):
        with pytest.raises(IdentificationError, match=message):
            parse_columns(bad)
    log = synthetic_log(tmp_path / "log.csv", 1)
    with pytest.raises(
        IdentificationError,
        match=r"missing t \(column 't'\).*the file has time,pos_meas1.*--columns",
    ):
        read_any_log(log, "rigid-body")
    with pytest.raises(IdentificationError, match=r"missing tau1 \(column 'torque1'\)"):
        read_any_log(
            log,
            "rigid-body",
            parse_columns("t=time,q1=pos_meas1,q2=pos_meas2,tau1=torque1,tau2=tau_meas2"),
        )
    measured = read_any_log(log, "rigid-body", parse_columns("dfki"))
    commanded = read_any_log(log, "rigid-body", parse_columns("dfki-con"))
    raw = np.loadtxt(log, delimiter=",", skiprows=1)
    # the map picks the named columns: the measured torque is the noisy one (0.01 Nm, less
    # after the linear interpolation of the resampling)
    assert 0.006 < np.std(measured.tau - commanded.tau) < 0.0105
    assert measured.source_columns["tau1"] == "tau_meas1" and "tau1=tau_meas1" in measured.note
    assert np.interp(1.0, measured.t, measured.q[:, 0]) == pytest.approx(
        np.interp(1.0, raw[:, 0], raw[:, 1]), abs=1e-6
    )


def test_non_uniform_time_resampled_and_reported(tmp_path):
    log = read_any_log(synthetic_log(tmp_path / "log.csv", 2), "rigid-body", parse_columns("dfki"))
    steps = np.diff(log.t)
    assert np.ptp(steps) < 1e-12 * len(steps) and steps[0] == pytest.approx(2e-3, rel=1e-3)
    assert (
        log.resampled
        and "time not uniform" in log.note
        and "resampled to a uniform 2 ms grid" in log.note
    )
    assert "3.6 ms" in log.note
    fits.check_log(log.t, log.q, log.tau)  # what the fits require now holds
    # the resampled q is the recorded path: at the recorded times it matches to interpolation error
    raw = np.loadtxt(tmp_path / "log.csv", delimiter=",", skiprows=1)
    assert np.max(np.abs(np.interp(raw[5:-5, 0], log.t, log.q[:, 1]) - raw[5:-5, 2])) < 1e-4
    # a uniform log is left as it is
    uniform = tmp_path / "uniform.csv"
    rows = raw.copy()
    rows[:, 0] = np.arange(len(rows)) * 2e-3
    uniform.write_text(
        DFKI_HEADER + "\n" + "\n".join(",".join(f"{v:.12g}" for v in r) for r in rows) + "\n"
    )
    same = read_any_log(uniform, "rigid-body", parse_columns("dfki"))
    assert (
        not same.resampled and np.array_equal(same.q, rows[:, 1:3]) and "time uniform" in same.note
    )
    # a gap or time going back is refused, naming the row
    for change, message in ((lambda r: r.__setitem__((slice(300, None), 0), r[300:, 0] + 0.5), "a gap of 0.502 s at row 301"),
                            (lambda r: r.__setitem__((300, 0), r[298, 0]), "time does not increase at row 301")):  # fmt: skip
        bad = raw.copy()
        change(bad)
        path = tmp_path / "bad.csv"
        path.write_text(
            DFKI_HEADER + "\n" + "\n".join(",".join(f"{v:.12g}" for v in r) for r in bad) + "\n"
        )
        with pytest.raises(IdentificationError, match=message):
            read_any_log(path, "rigid-body", parse_columns("dfki"))


@pytest.fixture(scope="module")
def three_logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("logs")
    return [
        synthetic_log(folder / f"trajectory_{k:02d}.csv", 10 + k, duration=8.0) for k in range(3)
    ]


def test_several_logs_fitted_together_recover_the_arm(three_logs):
    logs = [read_any_log(p, "rigid-body", parse_columns("dfki")) for p in three_logs]
    fit = fits.fit_logs([(lg.t, lg.q, lg.tau) for lg in logs], cutoff=6.0, bootstrap=100)
    assert fit.extra["rotor_column"]  # the elbow rotor improves the left-out logs' prediction
    truth = {**TRUTH, **FRICTION}
    for name, value in truth.items():
        assert fit[name] == pytest.approx(value, rel=0.08, abs=0.004), name
    # the base parameters' intervals hold up to a processing bias of a few 0.1 % (the
    # Coulomb term's reversal shape: the bristle along the filtered path; it moves the
    # friction 1-3 %); on white noise these intervals are that narrow (+-0.2 %)
    for name, value in TRUTH.items():
        assert abs(fit[name] - value) <= 1.96 * fit.se[fit.names.index(name)] + 0.005 * value, name
    assert fit.extra["se_jackknife"] is not None and fit.extra["logs"] == [
        "log 1",
        "log 2",
        "log 3",
    ]
    assert not fit.extra["warnings"]  # every log excites every base parameter
    # one log alone is a wider fit of the same arm
    alone = fits.fit_logs(
        [(logs[0].t, logs[0].q, logs[0].tau)],
        cutoff=6.0,
        bootstrap=100,
        rotor=True,
        check_excitation=False,
    )
    assert alone.extra["se_jackknife"] is None
    assert alone["gravity_moment_1"] == pytest.approx(TRUTH["gravity_moment_1"], rel=0.05)


def test_rigid_body_logs_write_their_fitted_friction_not_the_papers(three_logs, tmp_path, capsys):
    out = tmp_path / "arm"
    args = [
        "identify",
        "--log",
        *map(str, three_logs),
        "--columns",
        "dfki",
        "--experiment",
        "rigid-body",
        "--cutoff",
        "6",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "resampled to a uniform 2 ms grid" in err and "tau1=tau_meas1" in err
    model = load_model(out)
    paper = DahlParams()
    for j in (1, 2):
        f = model.friction[j - 1]
        for k in ("coulomb_positive", "coulomb_negative", "viscous"):
            assert f[k].value == pytest.approx(FRICTION[f"joint{j}.{k}"], rel=0.15, abs=0.005), (
                j,
                k,
            )
            assert f[k].source.startswith("rigid-body logs") and f[k].se is not None
        assert f["coulomb_positive"].value < 0.2 * paper.coulomb[j - 1]
        assert f["sigma0"].source.startswith("assumed, not identified")
    assert model.arm["rotor_inertia_2"].value == pytest.approx(TRUTH["rotor_inertia_2"], rel=0.15)
    assert model.arm["rotor_inertia_1"].value == 0.0
    report = (out / "report.md").read_text()
    assert "tau1=tau_meas1, tau2=tau_meas2" in report and "resampled" in report
    assert all(v < 0.1 for row in model.validation["logs"] for v in row["torque_rms_relative"])
    assert (out / "data" / "rigid_body_3.csv").is_file() and (
        out / "figures" / "validation.png"
    ).is_file()
    # the model reaches the controllers with its rotor inertia
    assert (
        make_controller("id-dahl", model=str(out / "model.yaml")).arm.rotor_inertia_2
        == model.arm["rotor_inertia_2"].value
    )
    # several logs are for rigid-body only; a bad map is refused with nothing written
    bad = tmp_path / "bad"
    assert (
        main(
            [
                "identify",
                "--log",
                *map(str, three_logs[:2]),
                "--experiment",
                "friction",
                "--out",
                str(bad),
            ]
        )
        == 2
    )
    assert main(["identify", "--log", str(three_logs[0]), "--columns", "t=time,q1=nope", "--experiment", "rigid-body",
                 "--out", str(bad)]) == 2  # fmt: skip
    assert "missing q1 (column 'nope')" in capsys.readouterr().err
    assert not bad.exists()


def test_rotor_inertia_on_the_diagonal_and_zero_changes_nothing():
    q = np.array([[0.3, -1.1], [0.0, 2.0]])
    paper = ArmParams()
    c2 = np.cos(q[:, 1])
    expected = np.stack(
        [
            paper.inertia_11 + 2 * paper.coupling * c2,
            paper.inertia_22 + paper.coupling * c2,
            paper.inertia_22 + 0 * c2,
        ],
        -1,
    )
    m = mass_matrix(q, paper)
    # bit for bit the direct-drive formula
    assert np.array_equal(np.stack([m[:, 0, 0], m[:, 0, 1], m[:, 1, 1]], -1), expected)
    assert np.array_equal(mass_matrix(q, ArmParams(rotor_inertia_1=0.0, rotor_inertia_2=0.0)), m)
    geared = ArmParams(rotor_inertia_1=0.01, rotor_inertia_2=0.003)
    mg = mass_matrix(q, geared)
    assert np.allclose(mg - m, np.array([[0.01, 0.0], [0.0, 0.003]]), atol=1e-15)

    # the simulator and the controllers see it
    def response(arm):
        plant = ArmPlant(PlantParams(arm=arm), dt=1e-3)
        plant.reset(q=np.zeros(2), qdot=np.zeros(2), z=np.zeros(2))
        return plant.rollout(np.full((200, 2), [2.0, 0.5]))[1]

    assert not np.allclose(response(geared), response(paper))
    assert np.array_equal(response(ArmParams(rotor_inertia_2=0.0)), response(paper))
    torque = [make_controller("id-dahl", arm=arm).arm.rotor_inertia_2 for arm in (paper, geared)]
    assert torque == [0.0, 0.003]
    with pytest.raises(ValueError, match="rotor inertias must be >= 0"):
        ArmParams(rotor_inertia_2=-1e-3)
    assert geared.with_payload(0.5).rotor_inertia_2 == 0.003


def test_excitation_warning_names_the_log_and_the_parameter(tmp_path):
    good = read_any_log(synthetic_log(tmp_path / "good.csv", 3), "r", parse_columns("dfki"))
    # the shoulder barely moves: its inertia and gravity moment are not pinned down by this log
    still = read_any_log(
        synthetic_log(tmp_path / "still.csv", 4, amplitude=(0.01, 1.2), noise=0.03),
        "r",
        parse_columns("dfki"),
    )
    fit = fits.fit_logs(
        [(lg.t, lg.q, lg.tau) for lg in (good, still)],
        cutoff=6.0,
        bootstrap=200,
        names=["good.csv", "still.csv"],
    )
    warned = [w for w in fit.extra["warnings"]]
    assert warned and all(w.startswith("still.csv does not excite") for w in warned)
    assert any("inertia_11" in w for w in warned)
    excitation = {e["log"]: e["parameters"] for e in fit.extra["excitation"]}
    assert excitation["still.csv"]["inertia_11"]["relative_se"] > fits.EXCITATION_RELATIVE_SE
    assert excitation["good.csv"]["inertia_11"]["relative_se"] < fits.EXCITATION_RELATIVE_SE


def _late(log, samples: int):
    """The log with its torque logged ``samples`` periods late (row k holds the torque of
    row k - samples): the motion at t belongs with the torque logged at t + samples dt."""
    tau = np.concatenate([np.repeat(log.tau[:1], samples, axis=0), log.tau[:-samples]])
    return log.t, log.q, tau


def test_delay_aligns_a_torque_logged_late(three_logs):
    log = read_any_log(three_logs[0], "rigid-body", parse_columns("dfki"))
    dt = float(log.t[1] - log.t[0])
    part = _late(log, 10)  # 20 ms late
    # delay 0 is the torque as logged, bit for bit
    X0, y0 = fits.log_rows(*part, cutoff=6.0)
    Xd, yd = fits.log_rows(*part, cutoff=6.0, delay=0.0)
    assert np.array_equal(X0, Xd) and np.array_equal(y0, yd)
    aligned = fits.fit_logs([part], cutoff=6.0, bootstrap=50, rotor=True, check_excitation=False,
                            delay=10 * dt)  # fmt: skip
    as_logged = fits.fit_logs([part], cutoff=6.0, bootstrap=50, rotor=True, check_excitation=False)
    assert aligned.extra["delay_s"] == pytest.approx(10 * dt)
    # aligned, the residual is the noise's (0.01 Nm through the filter) and the arm is back
    assert max(aligned.extra["rms"]) < 0.5 * min(as_logged.extra["rms"])
    for name in ("inertia_11", "gravity_moment_1", "gravity_moment_2"):
        assert aligned[name] == pytest.approx(TRUTH[name], rel=0.05), name
    # the prediction takes the same alignment
    pred, meas = fits.predict_logs(aligned.value, *part, cutoff=6.0, delay=10 * dt)
    assert np.sqrt(np.mean((pred - meas) ** 2)) < 0.02
    with pytest.raises(IdentificationError, match="shorter than the cut edge"):
        fits.log_rows(*part, cutoff=6.0, delay=0.6)


def test_equal_log_weights_do_not_let_a_long_log_outvote_a_short_one(tmp_path):
    """A 4 s log of the arm and a 16 s log of an arm 20 % heavier: row weights lean to the
    long log, equal log weights less."""
    heavy = {k: 1.2 * v for k, v in TRUTH.items()}
    short = read_any_log(
        synthetic_log(tmp_path / "a.csv", 3, duration=5.0), "a", parse_columns("dfki")
    )
    long = read_any_log(synthetic_log(tmp_path / "b.csv", 4, duration=17.0, truth=heavy), "b",
                        parse_columns("dfki"))  # fmt: skip
    parts = [(lg.t, lg.q, lg.tau) for lg in (short, long)]
    rows = [fits.log_rows(*p, cutoff=6.0) for p in parts]
    w = fits.log_weights(rows)
    assert w[0] * w[0] * len(rows[0][1]) == pytest.approx(w[1] * w[1] * len(rows[1][1]))
    kw = {"cutoff": 6.0, "bootstrap": 50, "rotor": True, "check_excitation": False}
    by_rows = fits.fit_logs(parts, **kw)
    by_logs = fits.fit_logs(parts, weight_logs=True, **kw)
    assert by_logs.extra["weight_logs"] and not by_rows.extra["weight_logs"]
    # each log alone gives its own arm (1.0, 1.2); together the long log (four times the
    # rows) pulls every base parameter up less with equal log weights
    r = np.array([by_rows[n] / TRUTH[n] for n in fits.RIGID_NAMES])
    e = np.array([by_logs[n] / TRUTH[n] for n in fits.RIGID_NAMES])
    assert np.all(r > e) and np.mean(r - e) > 0.03, (r, e)
    # the reported residual is of the rows as logged, not as weighted
    pm = [fits.predict_logs(by_logs.value, *p, cutoff=6.0) for p in parts]
    rms = np.sqrt(np.mean(np.concatenate([p - m for p, m in pm]) ** 2, axis=0))
    assert np.allclose(by_logs.extra["rms"], rms, rtol=1e-9)


def test_torque_bias_is_fitted_and_predicted_when_asked(three_logs):
    """``fit_logs(..., bias=True)`` fits a constant torque per joint: logs whose torque
    reads 0.05 / -0.03 Nm off give the fit of the same logs without the offsets plus
    exactly those offsets, every other parameter the same; without
    the term the offset goes into the friction and the rigid body; predict_logs takes the
    longer parameter vector."""
    logs = [read_any_log(p, "rigid-body", parse_columns("dfki")) for p in three_logs]
    offset = np.array([0.05, -0.03])
    parts = [(lg.t, lg.q, lg.tau + offset) for lg in logs]
    kw = {"cutoff": 6.0, "bootstrap": 50, "rotor": True, "check_excitation": False}
    clean = fits.fit_logs([(lg.t, lg.q, lg.tau) for lg in logs], bias=True, **kw)
    biased = fits.fit_logs(parts, bias=True, **kw)
    assert biased.names[-2:] == fits.BIAS_NAMES and biased.extra["bias"]
    # the offset goes into the bias and nowhere else (the column spans a constant torque)
    assert biased.value[-2:] - clean.value[-2:] == pytest.approx(offset, abs=1e-9)
    assert biased.value[:-2] == pytest.approx(clean.value[:-2], rel=1e-9, abs=1e-12)
    assert np.all(np.abs(clean.value[-2:]) < 0.02)  # the synthetic arm has none (model error only)
    plain = fits.fit_logs(parts, **kw)
    assert abs(plain["gravity_moment_1"] / clean["gravity_moment_1"] - 1) > 1e-3
    pred, meas = fits.predict_logs(biased.value, *parts[0], cutoff=6.0)
    assert np.sqrt(np.mean((pred - meas) ** 2)) < 0.02
    X, _ = fits.log_rows(*parts[0], cutoff=6.0, bias=True)
    assert (
        X.shape[2] == len(fits.LOG_NAMES) + 2
        and np.all(X[:, 0, -2] == 1)
        and np.all(X[:, 1, -2] == 0)
    )


def test_between_log_term_widens_the_base_parameters_in_quadrature(three_logs):
    log = read_any_log(three_logs[0], "rigid-body", parse_columns("dfki"))
    kw = {"cutoff": 6.0, "bootstrap": 50, "rotor": True, "check_excitation": False}
    plain = fits.fit_logs([(log.t, log.q, log.tau)], **kw)
    between = np.array([0.01, 0.002, 0.003, 0.02, 0.01, 0.001])
    wide = fits.fit_logs([(log.t, log.q, log.tau)], between_se=between, **kw)
    assert np.array_equal(wide.value, plain.value)
    assert np.allclose(wide.se[:6] ** 2, plain.se[:6] ** 2 + between**2)
    assert np.array_equal(wide.se[6:], plain.se[6:])  # friction: as the bootstrap says
    assert wide.extra["se_between"] == between.tolist()
    for bad in ([0.01] * 5, [0.01] * 5 + [-1.0], [0.01] * 5 + [np.nan]):
        with pytest.raises(IdentificationError, match="between_se"):
            fits.fit_logs([(log.t, log.q, log.tau)], between_se=bad, **kw)


class _Single:
    def __init__(self, value, se):
        self.value, self.se = np.full(6, value, dtype=float), np.full(6, se, dtype=float)


def test_between_log_se_is_the_spread_beyond_the_logs_own_errors():
    values = [0.10, 0.12, 0.14, 0.11]
    same = fits.between_log_se([_Single(v, 0.005) for v in values])
    # equal errors: the sample variance less the error variance
    assert same == pytest.approx(np.sqrt(np.var(values, ddof=1) - 0.005**2))
    # a fifth log with a huge error does not hide the others' spread (DerSimonian-Laird)
    more = fits.between_log_se([_Single(v, 0.005) for v in values] + [_Single(0.12, 0.5)])
    assert more == pytest.approx(same, rel=0.25)
    # spread within the errors: no between-log term
    assert np.all(fits.between_log_se([_Single(v, 0.05) for v in values]) == 0.0)
    with pytest.raises(IdentificationError, match="at least 3"):
        fits.between_log_se([_Single(0.1, 0.01)] * 2)


def test_between_session_se_is_the_day_to_day_spread_beyond_the_sessions_own_errors():
    """Two sessions: tau^2 = (d^2 - se_1^2 - se_2^2) / 2 (the spread of two draws beyond
    their own errors); no term when the difference is within the errors; one session is
    refused."""
    got = fits.between_session_se([_Single(0.10, 0.004), _Single(0.13, 0.003)])
    assert got == pytest.approx(np.full(6, np.sqrt((0.03**2 - 0.004**2 - 0.003**2) / 2)))
    assert np.all(fits.between_session_se([_Single(0.10, 0.02), _Single(0.11, 0.02)]) == 0.0)
    with pytest.raises(IdentificationError, match="at least 2 sessions"):
        fits.between_session_se([_Single(0.1, 0.01)])


def _session_rows(theta, seed, n_logs, rows=400):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_logs):
        X = rng.normal(size=(rows, 2, len(theta)))
        out.append((X, X @ theta + rng.normal(0.0, 1e-3, (rows, 2))))
    return out


def test_leave_one_session_out_predicts_each_day_from_the_other_only():
    """A day whose arm differs (every parameter x1.2) is predicted from the other day's fit
    alone: its error is the difference, which leave-one-log-out within a day (the earlier
    scheme) cannot see; two days of the same arm predict each other to the noise."""
    from benchmarks import identification_real_sessions as ses

    theta = np.array([0.3, -0.2, 0.5])
    same = _session_rows(theta, 0, 3) + _session_rows(theta, 1, 2)
    days = ["a"] * 3 + ["b"] * 2
    score, per = ses.leave_one_session_out(same, days, weight_logs=True)
    assert np.all(score < 2e-3) and set(per) == {"a", "b"}
    other = _session_rows(theta, 0, 3) + _session_rows(1.2 * theta, 1, 2)
    score, per = ses.leave_one_session_out(other, days, weight_logs=False)
    # either way the error is 0.2 theta on unit-normal columns: 0.2 |theta| per joint
    for day in ("a", "b"):
        assert per[day] == pytest.approx(np.full(2, 0.2 * np.linalg.norm(theta)), rel=0.1)
    # fitted on other rows (another torque column), scored on the targets given
    scaled = [(X, 1.5 * y) for X, y in same]
    score, _ = ses.leave_one_session_out(scaled, days, weight_logs=True, targets=same)
    assert score == pytest.approx(np.full(2, 0.5 * np.linalg.norm(theta)), rel=0.1)
    with pytest.raises(ValueError, match="two sessions"):
        ses.leave_one_session_out(same, ["a"] * 5, weight_logs=False)


def test_session_study_rows_are_the_fits_rows_and_the_alternatives_add_columns(three_logs):
    """The study's default model class builds exactly :func:`fits.log_rows` (so the study
    scores the model the benchmark fits); a tanh Coulomb shape changes only the Coulomb
    columns, a Stribeck term adds one column per joint, the rotor off drops one."""
    from benchmarks import identification_real_sessions as ses

    log = read_any_log(three_logs[0], "rigid-body", parse_columns("dfki"))
    for delay, bias in ((0.0, True), (-0.008, True), (-0.008, False)):
        X, y = fits.log_rows(log.t, log.q, log.tau, 5.0, delay=delay, bias=bias)
        Xs, ys = ses.rows(log, ses.Setting(cutoff=5.0, delay=delay, bias=bias))
        assert np.array_equal(X, Xs) and np.array_equal(y, ys)
    tanh = ses.rows(log, ses.Setting(cutoff=5.0, coulomb="tanh:0.1"))[0]
    coulomb = [
        fits.LOG_NAMES.index(f"joint{j}.coulomb_{d}")
        for j in (1, 2)
        for d in ("positive", "negative")
    ]
    others = [k for k in range(X.shape[2]) if k not in coulomb]
    assert np.array_equal(tanh[:, :, others], Xs[:, :, others])
    assert not np.allclose(tanh[:, :, coulomb], Xs[:, :, coulomb])
    assert ses.rows(log, ses.Setting(cutoff=5.0, stribeck=0.05))[0].shape[2] == X.shape[2] + 2
    assert ses.rows(log, ses.Setting(cutoff=5.0, rotor=False))[0].shape[2] == X.shape[2] - 1
    calib = ses.rows(log, ses.Setting(cutoff=5.0, bias=True, offset=True))[0]
    assert np.array_equal(calib[:, :, : X.shape[2]], Xs)
    assert np.array_equal(calib[:, 0, -4], np.ones(len(calib))) and np.all(calib[:, 1, -4] == 0)
    q_mid = np.interp(log.t[int(0.5 / 2e-3)], log.t, log.q[:, 0])  # first row kept: t = 0.5 s
    assert calib[0, 0, -2] == pytest.approx(9.81 * np.cos(q_mid), abs=0.05)
    assert np.array_equal(calib[:, 0, -1], calib[:, 1, -1])
    around = ses.around(ses.Setting(cutoff=5.0, delay=-0.008, rotor=False))
    assert len(around) == 1 + sum(len(v) - 1 for v in ses.GRID.values())


def test_between_terms_split_the_spread_within_a_day_from_the_spread_between_days(tmp_path):
    """The benchmark's two variance components on synthetic logs of two days, the second
    day's torque read 15 % high (as DFKI's elbow on 20220812): the between-day term is the
    days' difference beyond their errors (gravity_moment_1 about 0.15 x 0.349 / sqrt 2),
    the within-day term far smaller (the same arm in every log of a day)."""
    from types import SimpleNamespace

    from benchmarks import identification_real as real
    from benchmarks import identification_real_sessions as ses

    logs = []
    for k in range(6):
        lg = read_any_log(synthetic_log(tmp_path / f"d{k}.csv", 40 + k, duration=8.0), "rigid-body",
                          parse_columns("dfki"))  # fmt: skip
        logs.append(SimpleNamespace(t=lg.t, q=lg.q, tau=lg.tau * (1.15 if k >= 3 else 1.0)))
    days = ["a"] * 3 + ["b"] * 3
    setting = ses.Setting(cutoff=6.0, delay=0.0, rotor=False, weight_logs=True)
    within, between, refused = real.between_terms(
        logs, days, setting, 100, [f"d{k}" for k in range(6)]
    )
    k = fits.RIGID_NAMES.index("gravity_moment_1")
    assert between[k] == pytest.approx(0.15 * TRUTH["gravity_moment_1"] / np.sqrt(2), rel=0.25)
    assert within[k] < 0.2 * between[k] and not refused
    assert within[5] == between[5] == 0.0  # no rotor column: nothing fitted, no spread


@pytest.mark.slow
@pytest.mark.skipif(
    not REAL.is_dir(), reason="the DFKI excerpt (benchmarks/data) is not in this checkout"
)
def test_real_dfki_model_class_is_the_best_leave_one_session_out():
    """The benchmark's model class (5 Hz, torque 8 ms ahead, Dahl Coulomb, no Stribeck, no
    rotor column, equal log weights, a torque bias per joint), chosen on the development
    logs only by leave-one-session-out: no setting one factor away on the grid, nor another
    calibration term, scores better."""
    from benchmarks import identification_real as real

    dev = [real.load(REAL, s) for s in real.DEVELOPMENT]
    best, lines = real.choose(dev, [real._session(s) for s in real.DEVELOPMENT])
    got = (
        best.cutoff,
        best.delay,
        best.coulomb,
        best.stribeck,
        best.rotor,
        best.weight_logs,
        best.bias,
        best.offset,
    )
    assert got == (
        real.CUTOFF,
        real.DELAY,
        "dahl",
        None,
        real.ROTOR,
        real.WEIGHT_LOGS,
        real.BIAS,
        False,
    )
    assert lines[-2] == f"-> {best.label()}"


@pytest.mark.slow
@pytest.mark.skipif(
    not REAL.is_dir(), reason="the DFKI excerpt (benchmarks/data) is not in this checkout"
)
def test_real_dfki_development_logs_give_dfki_sized_base_parameters():
    """The committed excerpt of DFKI's records, development logs only (trajectories 00-02 and
    the 20220812 records): fitted together, the base parameters are within 10 % of DFKI's
    own identification (a single weakly exciting
    log is not: trajectory_00 alone gives a gravity moment about 35 % low, with a warning)."""
    from benchmarks import identification_real as real

    theta, _ = real.dfki_theta(REAL / "model_parameters.yml")
    logs = [real.load(REAL, s) for s in real.DEVELOPMENT]
    fit = fits.fit_logs(
        [(lg.t, lg.q, lg.tau) for lg in logs],
        cutoff=real.CUTOFF,
        bootstrap=50,
        check_excitation=False,
    )
    for i, name in enumerate(fits.RIGID_NAMES):
        assert fit.value[i] == pytest.approx(theta[i], rel=0.1), name
    alone = fits.fit_logs(
        [(logs[0].t, logs[0].q, logs[0].tau)],
        cutoff=real.CUTOFF,
        bootstrap=100,
        names=["trajectory_00"],
    )
    assert alone["gravity_moment_1"] < 0.8 * theta[3]
    assert any(w.startswith("trajectory_00 does not excite") for w in alone.extra["warnings"])


@pytest.mark.slow
def test_lab_elbow_open_loop_replay_is_ill_conditioned_and_the_report_says_so():
    """Issue 34: on `lab` joint 2's open-loop replay "sticks at 0" with ~100 % error. The replay
    is not wrong and neither is the fit: the elbow's torque there is nearly all friction, and
    even the *true* plant, replaying the logged torque, sticks and misses as much."""
    import dataclasses

    from dahl_gym import open_arm
    from dahl_gym.identification.report import (
        FRICTION_DOMINATED,
        Fits,
        _rigid_parts,
        build_model,
        format_report,
        run_experiments,
        validate,
    )
    from dahl_gym.scenarios import get_scenario

    arm = open_arm("sim", scenario="lab", rng=0)
    try:
        log = run_experiments(arm, only="rigid-body", seed=0, progress=False)["rigid-body"]
    finally:
        arm.close()
    _, part = _rigid_parts(log)
    t, q, tau = log.t[part], log.q[part], log.tau[part]
    dt = float(t[1] - t[0])
    q_f, qdot, _, _ = fits.filtered_motion(q, tau, dt)
    truth = get_scenario("lab").truth_params()
    plant = ArmPlant(truth, dt=dt)
    k0 = int(0.5 / dt)
    plant.reset(q=q_f[k0], qdot=qdot[k0], z=np.array([truth.friction.coulomb[j] / truth.friction.sigma0[j] * np.sign(qdot[k0, j])
                                                      for j in range(2)]))  # fmt: skip
    _, v_sim, _ = plant.rollout(tau[k0:-1])
    err = np.sqrt(np.mean((v_sim[:, 0] - qdot[k0 + 1 :]) ** 2, axis=0)) / np.sqrt(
        np.mean(qdot[k0 + 1 :] ** 2, axis=0)
    )
    assert err[1] > 0.5 > err[0]  # the truth itself cannot replay the elbow
    assert np.mean(np.abs(v_sim[:, 0, 1]) < 1e-3) > 0.2  # and sticks for a good part of it
    model = build_model(Fits(), {}, {}, {})
    validation = validate(model, log, part)
    assert validation["friction_share"][1] > FRICTION_DOMINATED > validation["friction_share"][0]
    text = format_report(dataclasses.replace(model, validation=validation), Fits())
    assert "joint 2: its torque on this segment is" in text and "not the fit" in text
    assert "joint 1: its torque on this segment" not in text
    # the same log alone through the rigid-body-log path: lab's own friction comes out (not the
    # paper's), and the rotor column, which makes inertia_22 negative here, is not kept
    fit_part, _ = _rigid_parts(log)
    alone = fits.fit_logs(
        [(log.t[fit_part], log.q[fit_part], log.tau[fit_part])],
        bootstrap=100,
        check_excitation=False,
    )
    assert not alone.extra["rotor_column"] and "not physical" in alone.extra["rotor_dropped"]
    assert alone["joint2.coulomb_negative"] == pytest.approx(truth.coulomb_negative[1], rel=0.1)
    assert alone["gravity_moment_1"] == pytest.approx(truth.arm.gravity_moment_1, rel=0.02)

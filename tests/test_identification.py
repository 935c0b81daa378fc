"""dahl_gym.identification: the fits recover a known plant, the intervals cover the truth,
the model file round-trips and is checked, bad logs are refused with nothing written, and
--model / model= reach the controllers."""

from __future__ import annotations

import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import dahl_gym  # noqa: F401 (registers the envs)
from baselines import make_controller
from dahl_gym import open_arm
from dahl_gym.identification import IdentifiedModel, ModelFileError, load_model
from dahl_gym.identification.report import identify
from dahl_gym.params import ArmParams, DahlParams
from dahl_gym.scenarios import get_scenario
from dahl_gym_cli import main

pytest.importorskip("scipy")

from benchmarks.identification import truth_values  # noqa: E402

PAPER_LAB_IO = Path(dahl_gym.__file__).parent / "data" / "identification" / "paper-lab-io.yaml"


@pytest.fixture(scope="module")
def identified(tmp_path_factory) -> tuple[IdentifiedModel, Path]:
    """One whole identification of the paper plant seen through lab's sensing and actuation."""
    out = tmp_path_factory.mktemp("ident") / "my_arm"
    model = identify(
        open_arm("sim", scenario=str(PAPER_LAB_IO), rng=0), out=out, seed=0, progress=False
    )
    return model, out


def test_known_plant_recovered(identified):
    model, out = identified
    truth = truth_values(PAPER_LAB_IO)
    est = model.estimates()
    for key, value in truth.items():
        assert est[key].value == pytest.approx(value, rel=0.02), key
    inside = sum(est[k].ci95[0] <= v <= est[k].ci95[1] for k, v in truth.items())
    assert inside >= 0.9 * len(truth)
    # nothing outside the paper's model class is reported as identified
    assert not [k for k, e in est.items() if k not in truth and e.source == "identified"]
    assert model.validation["torque_rms_relative"][0] < 0.05
    # the rigid-body fallback compared both and kept the identified rigid body (here the
    # nominal one is the truth, so the two predictions are within noise of each other)
    check = model.validation["rigid_body_check"]
    assert check["used"] == "identified" and len(check["nominal_torque_rms_relative"]) == 2
    assert model.estimates()["arm.inertia_11"].source == "identified"
    for name in (
        "model.yaml",
        "report.md",
        "data/friction.csv",
        "data/presliding.csv",
        "data/rigid_body.csv",
        "figures/friction_joint1.png",
        "figures/friction_joint2.png",
        "figures/presliding.png",
        "figures/validation.png",
    ):
        assert (out / name).is_file(), name
    assert not list(out.parent.glob(".my_arm.*"))  # no staging folder left


@pytest.mark.slow
def test_intervals_cover_the_truth_over_seeds(tmp_path):
    truth = truth_values(PAPER_LAB_IO)
    inside = total = 0
    for seed in range(10):
        model = identify(
            open_arm("sim", scenario=str(PAPER_LAB_IO), rng=seed),
            out=tmp_path / f"s{seed}",
            seed=seed,
            progress=False,
        )
        for key, value in truth.items():
            e = model.estimates()[key]
            assert e.value == pytest.approx(value, rel=0.02), (seed, key)
            inside += e.ci95[0] <= value <= e.ci95[1]
            total += 1
    assert inside >= 0.9 * total


def test_fitted_values_written_on_a_rig_unlike_the_nominal(identified, tmp_path):
    """The model file holds the fitted values, not the nominal ones: the recorded logs with
    every torque scaled by 1.3 are exactly the logs of a plant 1.3x the paper's in every
    parameter (inertias, gravity moments, sigma0, Coulomb levels, viscous: the equations of
    motion and the Dahl model are linear in them at a fixed motion), so a fit from them
    must find 1.3x the truth, 30 % from every nominal value (the slow seeded tests on
    other rigs aside, the one default-suite rig's truth is the nominal model)."""
    from dahl_gym.identification.report import DATA_FILES, load_log

    _, out = identified
    scale = 1.3
    logs = {}
    for name, file in DATA_FILES.items():
        log = load_log(out / "data" / file, name)
        log.tau = scale * log.tau
        logs[name] = log
    model = identify(logs=logs, out=tmp_path / "heavier", progress=False)
    written = load_model(tmp_path / "heavier").estimates()
    assert model.estimates() == written
    for key, value in truth_values(PAPER_LAB_IO).items():
        assert written[key].source == "identified", key
        assert written[key].value == pytest.approx(scale * value, rel=0.02), key
    assert written["arm.gravity"].value == ArmParams().gravity  # fixed, not fitted
    assert model.validation["rigid_body_check"]["used"] == "identified"


def test_model_file_round_trip(identified, tmp_path):
    model, out = identified
    loaded = load_model(out / "model.yaml")
    assert loaded.estimates() == model.estimates()
    assert loaded.arm_params() == model.arm_params() and loaded.dahl_params() == model.dahl_params()
    again = tmp_path / "again.yaml"
    again.write_text(loaded.to_yaml())
    assert load_model(again).estimates() == model.estimates()
    assert load_model(out).path == str(out / "model.yaml")  # a folder means its model.yaml


def _edit(src: Path, dst: Path, old: str, new: str) -> Path:
    text = src.read_text()
    assert old in text
    dst.write_text(text.replace(old, new, 1))
    return dst


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("  inertia_11:\n", "  inertia_33:\n", "arm.inertia_33: unknown key"),
        ("unit: Nm/rad", "unit: N/rad", "friction.joint1.sigma0.unit: wrong unit"),
        (
            "    sigma0:\n      value: ",
            "    sigma0:\n      value: -",
            "friction.joint1.sigma0: must be > 0 (a stiffness)",
        ),
        (
            "format: dahl-gym-model/1",
            "format: dahl-gym-model/1\ncolour: red",
            "colour: unknown key",
        ),
    ],
)
def test_bad_model_file(identified, tmp_path, old, new, message):
    _, out = identified
    bad = _edit(out / "model.yaml", tmp_path / "bad.yaml", old, new)
    with pytest.raises(ModelFileError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_model(bad)
    assert main(["reproduce", "--model", str(bad), "--out", str(tmp_path / "rep")]) == 2
    assert not (tmp_path / "rep").exists()


def _log_with(src: Path, dst: Path, change) -> Path:
    lines = src.read_text().splitlines()
    dst.write_text("\n".join(change(lines)) + "\n")
    return dst


def _drop_column(lines, name):
    header = lines[0].split(",")
    i = header.index(name)
    return [",".join(c for k, c in enumerate(line.split(",")) if k != i) for line in lines]


def _set_cell(lines, row, column, value):
    header = lines[0].split(",")
    cells = lines[row].split(",")
    cells[header.index(column)] = value
    return lines[:row] + [",".join(cells)] + lines[row + 1 :]


def _keep_rows(lines, fraction):
    return lines[: 1 + int(fraction * (len(lines) - 1))]


def _freeze_joint(lines, joint):
    """Joint ``joint``'s position held at its first value (it never slid)."""
    header = lines[0].split(",")
    i = header.index(f"q{joint}")
    first = lines[1].split(",")[i]
    out = [lines[0]]
    for line in lines[1:]:
        cells = line.split(",")
        cells[i] = first
        out.append(",".join(cells))
    return out


@pytest.mark.parametrize(
    "experiment, change, message",
    [
        ("friction", lambda ls: _drop_column(ls, "tau2"), "missing column(s) tau2"),
        ("friction", lambda ls: _set_cell(ls, 500, "q1", "nan"), "NaN or inf"),
        ("friction", lambda ls: _set_cell(ls, 500, "t", "0.5004"), "time is not uniform"),
        ("friction", lambda ls: _keep_rows(ls, 0.75), "too few plateaus"),
        ("friction", lambda ls: _freeze_joint(ls, 2), "joint 2 never left presliding"),
        ("presliding", lambda ls: _drop_column(ls, "q2"), "missing column(s) q2"),
    ],
)
def test_bad_log_refused_and_nothing_written(
    identified, tmp_path, capsys, experiment, change, message
):
    _, out = identified
    src = out / "data" / f"{experiment}.csv"
    bad = _log_with(src, tmp_path / "bad.csv", change)
    target = tmp_path / "fit"
    assert (
        main(
            [
                "identify",
                "--log",
                str(bad),
                "--experiment",
                experiment,
                "--out",
                str(target),
                "--no-progress",
            ]
        )
        == 2
    )
    assert message in capsys.readouterr().err
    assert not target.exists() and not list(tmp_path.glob(".fit.*"))


def test_fit_from_a_log(identified, tmp_path):
    """--log: the recorded friction log alone gives the same friction numbers."""
    model, out = identified
    target = tmp_path / "from_log"
    assert (
        main(
            [
                "identify",
                "--log",
                str(out / "data" / "friction.csv"),
                "--experiment",
                "friction",
                "--out",
                str(target),
                "--no-progress",
            ]
        )
        == 0
    )
    fitted = load_model(target)
    for j in (1, 2):
        key = f"friction.joint{j}.coulomb_positive"
        assert fitted.estimates()[key].value == pytest.approx(
            model.estimates()[key].value, rel=2e-3
        )
    assert fitted.arm["inertia_11"].source == "nominal"


def test_model_reaches_the_controllers_and_envs(identified, tmp_path):
    model, out = identified
    path = str(out / "model.yaml")
    for name in ("id-static", "id-dahl", "pd-static", "pd-dahl", "pd-dahl+dob"):
        c = make_controller(name, model=path)
        base = getattr(c, "baseline", c)
        assert base.arm == model.arm_params() and base.friction == model.dahl_params()
    # an exported policy's base is rebuilt from gains(), which carries the model
    c = make_controller("pd-dahl", model=path)
    rebuilt = make_controller("pd-dahl", **c.gains())
    assert rebuilt.arm == c.arm and rebuilt.friction == c.friction
    assert "model" not in make_controller("pd-dahl").gains()
    env = gym.make("DahlArmResidual-v0", scenario="lab", model=path, observe_disturbance=True)
    control = env.unwrapped.core.control
    assert control.baseline.arm == model.arm_params() and control.observer.arm == model.arm_params()
    env.close()
    # the CLI: reproduce with --model differs from the paper model on the same rig
    assert (
        main(["reproduce", "--scenario", "lab", "--model", path, "--out", str(tmp_path / "rep")])
        == 0
    )


def test_scenario_base_model(identified, tmp_path):
    model, out = identified
    shutil.copy(out / "model.yaml", tmp_path / "model.yaml")
    (tmp_path / "rig.yaml").write_text(
        "name: around-my-arm\nbase_model: model.yaml\nmismatch:\n  payload: 0.1\n"
    )
    scenario = get_scenario(tmp_path / "rig.yaml")
    assert scenario.nominal() == (model.arm_params(), model.dahl_params())
    assert scenario.truth_params().arm == model.arm_params().with_payload(0.1)
    env = gym.make("DahlArmResidual-v0", scenario=str(tmp_path / "rig.yaml"))
    assert (
        env.unwrapped.core.control.baseline.arm == model.arm_params()
    )  # the controllers default to it
    env.close()
    (tmp_path / "bad.yaml").write_text("name: x\nbase_model: missing.yaml\n")
    with pytest.raises(ValueError, match="base_model: .*no such model file"):
        get_scenario(tmp_path / "bad.yaml")


@pytest.mark.parametrize("name", ["id-static", "pd-static", "id-dahl", "pd-dahl"])
def test_asymmetric_coulomb_levels(name):
    """fc+ forward, fc- back: the static terms directly, the Dahl ones through the observer's bound."""
    sym = DahlParams()
    asym = DahlParams(coulomb=(1.5, 1.0), coulomb_negative=(0.5, 0.8))
    for sign, level in ((1.0, asym.coulomb), (-1.0, asym.coulomb_negative)):
        q, qdot = np.zeros((1, 2)), np.full((1, 2), sign * 0.5)
        torques = {}
        for label, fr in (("sym", sym), ("asym", asym)):
            c = make_controller(name, friction=fr, arm=ArmParams())
            c.reset(1)
            for _ in range(200):  # the observers relax to their bound at constant speed
                torques[label] = c.step(qdot, np.zeros((1, 2)), q, qdot)
        expected = sign * (np.asarray(level) - np.asarray(sym.coulomb))
        np.testing.assert_allclose(torques["asym"] - torques["sym"], expected[None, :], atol=1e-6)


def test_robust_rigid_body_fit_recovers_a_known_plant():
    """The rigid-body fit (soft-l1 by reweighted least squares) recovers known base
    parameters from a Fourier excitation whose torque carries sparse one-sided spikes (what
    a wrong friction removal leaves); plain least squares is pulled off by them."""
    from dahl_gym.identification import fits
    from dahl_gym.identification.experiments import (
        EXCITATION_PERIOD,
        _fourier,
        excitation_candidates,
    )

    theta = np.array([0.3353, 0.01267, 0.01218, 1.1731, 0.04685])
    a, b = excitation_candidates(count=1)[0]
    t = np.arange(0, 3 * EXCITATION_PERIOD, 0.01)
    q, w, acc = _fourier(0.3 * a, 0.3 * b, t, 2 * np.pi / EXCITATION_PERIOD)
    Y = fits.regressor(q, w, acc)
    rng = np.random.default_rng(0)
    y = Y @ theta + rng.normal(0.0, [0.01, 0.002], size=(len(t), 2))
    spikes = rng.random(len(t)) < 0.03
    y[spikes] += [0.5, 0.1]
    got = fits.fit_rigid_body(Y, y)
    np.testing.assert_allclose(got.value, theta, rtol=0.01)
    plain = np.linalg.lstsq(Y.reshape(-1, 5), y.reshape(-1), rcond=None)[0]
    assert np.max(np.abs(plain / theta - 1)) > 2 * np.max(np.abs(got.value / theta - 1))


def test_friction_fit_takes_12_of_15_plateaus_and_names_the_missing():
    """15 planned speeds per direction: up to three may be lost (stick-slip); fewer than 12
    is an error listing the speeds that were found."""
    from dahl_gym.identification import fits
    from dahl_gym.identification.experiments import FRICTION_SPEEDS

    assert len(FRICTION_SPEEDS) == 15
    rng = np.random.default_rng(1)

    def plateaus(drop):
        out = []
        for sign in (1.0, -1.0):
            for i, v in enumerate(FRICTION_SPEEDS):
                if i in drop:
                    continue
                f = sign * 0.9 + 0.2 * sign * v
                out.append(fits.Plateau(1, 0, 1, sign * v, f + rng.normal(0, 1e-3), 1e-3))
        return out

    fit = fits.fit_friction_curve(plateaus({3, 4, 5}), 1, stribeck=False)
    assert fit["coulomb_positive"] == pytest.approx(0.9, rel=0.01) and fit[
        "viscous"
    ] == pytest.approx(0.2, rel=0.05)
    with pytest.raises(
        fits.IdentificationError,
        match=r"too few plateaus for joint 2: 11 forward.*found at \|v\| =",
    ):
        fits.fit_friction_curve(plateaus({3, 4, 5, 6}), 1)


def test_95_percent_intervals_are_t_quantile_wide_and_cover_95_percent():
    """Fit.ci95 is value +- t_0.975(dof) x se (2.052 at 27 degrees of freedom, the table's
    value), and over 300 noisy friction curves (900 intervals) it holds the truth about 95 %
    of the time: one standard error (about 68 %) or 1.96 everywhere would show."""
    from dahl_gym.identification import fits
    from dahl_gym.identification.experiments import FRICTION_SPEEDS

    rng = np.random.default_rng(5)
    truth = np.array([0.9, 0.7, 0.2])  # fc+, fc- (Nm), fv (Nm s/rad)
    inside = total = 0
    for draw in range(300):
        plateaus = [fits.Plateau(0, 0, 1, s * v, s * truth[0 if s > 0 else 1] + truth[2] * s * v + rng.normal(0, 2e-3), 2e-3)
                    for s in (1.0, -1.0) for v in FRICTION_SPEEDS]  # fmt: skip
        fit = fits.fit_friction_curve(plateaus, 0, stribeck=False)
        lo, hi = fit.ci95.T
        if draw == 0:
            assert fit.dof == 27
            np.testing.assert_allclose((hi - lo) / 2, 2.0518 * fit.se, rtol=1e-4)
            np.testing.assert_allclose((hi + lo) / 2, fit.value)
        inside += int(np.sum((lo <= truth) & (truth <= hi)))
        total += 3
    # binomial sd at 95 % over 900: 0.7 %; the Birge ratio may widen a little (>= 95 %)
    assert 0.92 <= inside / total <= 0.985, inside / total


def test_cogging_period_found_beside_plateau_offsets():
    """fit_ripple finds the cogging's period and amplitude in plateau residuals whose every
    plateau has its own offset (the period columns demeaned per plateau, Frisch-Waugh)."""
    from dahl_gym.identification import fits

    dt, k, amp = 1e-3, 48, 0.3
    theta = np.array([0.3353, 0.01267, 0.01218, 1.1731, 0.04685])
    pieces, plats, start, margin = [], [], 0, 60
    for v in (0.4, 0.8, 1.6):
        for sign in (1.0, -1.0):  # a triangle wave between -0.5 and 0.5 rad
            n = int(1.0 / v / dt)
            pieces.append(-sign * 0.5 + sign * np.arange(n) * v * dt)
            plats.append(fits.Plateau(0, start + margin, start + n - margin, sign * v))
            start += n
    q1 = np.concatenate(pieces)
    q = np.column_stack([q1, np.zeros_like(q1)])
    t = np.arange(len(q1)) * dt
    offsets = np.zeros_like(q1)
    for i, p in enumerate(plats):
        offsets[p.start - margin : p.stop + margin] = (
            0.05 * i
        )  # a level the friction curve does not explain
    tau = np.zeros_like(q)
    moving = np.sign(np.concatenate([np.diff(q1), [q1[-1] - q1[-2]]]))
    tau[:, 0] = (
        fits.regressor(fits._mid(q), np.zeros_like(q), np.zeros_like(q))[:, 0] @ theta
        + moving
        + offsets
    )
    tau[:, 0] += amp * np.sin(k * fits._mid(q)[:, 0])

    class Curve:
        value = np.array([1.0, 1.0, 0.0])

    ripple = fits.fit_ripple(plats, t, q, tau, theta, [Curve(), None])
    assert ripple[0]["periods"] == k and ripple[0]["amplitude"] == pytest.approx(amp, rel=0.05)


@pytest.mark.slow
def test_randomized_draw_seed_7_identifies(tmp_path):
    """A `randomized` draw (seed 7) whose elbow sticks and slips on some slow plateaus (a
    Stribeck slope steeper than the loop's damping) still gets >= 12 plateaus per direction."""
    from benchmarks.identification import frozen_draw

    rig = frozen_draw(7)
    model = identify(
        open_arm("sim", scenario=rig, rng=0), out=tmp_path / "r7", seed=0, progress=False
    )
    for j in (1, 2):
        assert model.estimates()[f"friction.joint{j}.coulomb_positive"].source == "identified"


def test_lost_plateaus_replaced_beside_the_stick_slip_band():
    """Plateaus lost in a band of speeds (stick-slip around the Stribeck velocity) are
    replaced one for one, at midpoints of neighbouring planned speeds that held, nearest
    the band first; nothing lost, nothing added; at most MAX_REPLACEMENTS."""
    from dahl_gym.identification.experiments import (
        FRICTION_SPEEDS,
        MAX_REPLACEMENTS,
        lost_speeds,
        replacement_speeds,
    )

    speeds = list(FRICTION_SPEEDS)
    assert replacement_speeds(speeds, speeds) == []
    forward = [v * 1.01 for i, v in enumerate(speeds) if i not in (1, 2, 3, 4)]  # 11 of 15 held
    backward = [v for i, v in enumerate(speeds) if i not in (2, 3)]
    assert lost_speeds(forward) == speeds[1:5]
    new = replacement_speeds(forward, backward)
    assert len(new) == 4
    band = (speeds[1], speeds[4])
    assert not any(band[0] <= v <= band[1] for v in new)
    # the midpoints of held neighbours nearest the band (the slowest held one, 0.005, has a lost neighbour)
    np.testing.assert_allclose(new, [np.sqrt(speeds[i] * speeds[i + 1]) for i in range(5, 9)])
    many = list(np.geomspace(0.005, 2.0, 30))
    held = [v for i, v in enumerate(many) if not 1 <= i <= 8]
    assert len(replacement_speeds(held, held, planned=many)) == MAX_REPLACEMENTS


@pytest.mark.slow
def test_stick_slip_draw_identifies_with_replacement_plateaus(tmp_path):
    """A `randomized` draw (seed 179, a development rig) whose elbow sticks and slips on
    four of its slow forward plateaus (Stribeck slope 5x the loop's damping, sigma1 0.4):
    11 of 15 held, too few alone; the replacements nearby bring it to >= 12 and it identifies."""
    from benchmarks.identification import frozen_draw

    rig = frozen_draw(179)
    model = identify(
        open_arm("sim", scenario=rig, rng=0), out=tmp_path / "r179", seed=0, progress=False
    )
    assert model.experiments["friction"]["replacement_speeds_rad_s"]["joint2"]
    for j in (1, 2):
        assert model.estimates()[f"friction.joint{j}.coulomb_positive"].source == "identified"


@pytest.mark.slow
def test_benchmark_errors_table_measures_the_models_error_and_sizes_ranges_from_it():
    """``python -m benchmarks.identification errors``: on the paper plant (its truth is in the
    model class) every relative error is the identification's own (< 2 %) and each range is
    the 0.05 floor; on a frozen randomized draw (friction outside the class) the Coulomb
    error is the truth's level over the identified mean of fc+ and fc-, and the range rounds
    the worst |error| up to 0.05."""
    import re

    from benchmarks.identification import model_errors

    table = model_errors([str(PAPER_LAB_IO)])
    rows = dict(
        re.findall(r"^\| (\S+) \| ([-+0-9.]+) % \| [0-9.]+ % \| \+-[0-9.]+ \|$", table, re.M)
    )
    assert len(rows) == 11, table  # 5 rigid-body parameters + 3 per joint
    assert all(abs(float(v)) < 2.0 for v in rows.values()), rows
    assert (
        "    sigma0: [[-0.05, 0.05], [-0.05, 0.05]]" in table
        and "    inertia_11: [-0.05, 0.05]" in table
    )

    table = model_errors(["randomized@13"])
    row = re.search(
        r"^\| coulomb\.joint1 \| ([-+0-9.]+) % \| ([0-9.]+) % \| \+-([0-9.]+) \|$", table, re.M
    )
    err, worst, width = float(row[1]), float(row[2]), float(row[3])
    assert (
        abs(err) == pytest.approx(worst, abs=0.051) and worst > 2.0
    )  # outside the model class: a real error
    assert width == pytest.approx(np.ceil(worst / 5.0 - 1e-9) * 0.05)


def test_identify_never_replaces_a_file_or_a_folder_of_other_things(identified, tmp_path, capsys):
    """--out that is a file, or a folder holding anything but an earlier identification, is
    refused before any arm time is spent, and left as it was; an earlier identification is
    replaced as a whole (the rerun)."""
    _, out = identified
    log = ["--log", str(out / "data" / "friction.csv"), "--experiment", "friction", "--no-progress"]
    afile = tmp_path / "scenario.yaml"
    afile.write_text("name: mine\n")
    assert main(["identify", *log, "--out", str(afile)]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert afile.read_text() == "name: mine\n" and sorted(p.name for p in tmp_path.iterdir()) == [
        "scenario.yaml"
    ]
    mine = tmp_path / "documents"
    mine.mkdir()
    (mine / "thesis.tex").write_text("x")
    assert main(["identify", *log, "--out", str(mine)]) == 2
    assert "holds other files and no earlier identification" in capsys.readouterr().err
    assert [p.name for p in mine.iterdir()] == ["thesis.tex"]
    project = tmp_path / "project"  # a data/ folder of one's own is not an identification either
    (project / "data").mkdir(parents=True)
    (project / "data" / "results.csv").write_text("1")
    assert main(["identify", *log, "--out", str(project)]) == 2
    assert "holds other files and no earlier identification" in capsys.readouterr().err
    assert (project / "data" / "results.csv").read_text() == "1" and not (
        project / "model.yaml"
    ).exists()
    again = tmp_path / "again"
    assert main(["identify", *log, "--out", str(again)]) == 0 and (again / "model.yaml").is_file()
    assert (
        main(["identify", *log, "--out", str(again)]) == 0 and (again / "model.yaml").is_file()
    )  # a rerun replaces it
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "again",
        "documents",
        "project",
        "scenario.yaml",
    ]

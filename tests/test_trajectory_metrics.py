import numpy as np
import pytest

from dahl_gym.metrics import improvement_percent, l2t, peak_error_deg_s
from dahl_gym.trajectory import desired_acceleration, desired_position, desired_velocity


def test_printed_w_d_formula():
    t = np.linspace(0, 10, 1001)
    e = np.exp(-2 * t**3)
    w1 = 4.7124 * t**2 * e + 4.2 * t**2 * e * np.sin(6 * t) + 4.2 * (1 - e) * np.cos(6 * t)
    w2 = 6.2832 * t**2 * e + 7.0896 * t**2 * e * np.sin(3 * t) + 3.5448 * (1 - e) * np.cos(3 * t)
    np.testing.assert_allclose(desired_velocity(t), np.stack([w1, w2], -1), atol=2e-4)


def test_derivatives_are_consistent():
    t = np.linspace(0.01, 10, 500)
    eps = 1e-6
    np.testing.assert_allclose(
        (desired_position(t + eps) - desired_position(t - eps)) / (2 * eps),
        desired_velocity(t),
        atol=1e-6,
    )
    np.testing.assert_allclose(
        (desired_velocity(t + eps) - desired_velocity(t - eps)) / (2 * eps),
        desired_acceleration(t),
        atol=1e-5,
    )


def test_starts_at_rest():
    np.testing.assert_array_equal(desired_velocity(0.0), [0.0, 0.0])
    np.testing.assert_array_equal(desired_acceleration(0.0), [0.0, 0.0])
    assert desired_velocity(np.zeros((3, 4))).shape == (3, 4, 2)


def test_l2t_hand_computed():
    # 3 samples (k = 0, 1, 2) at h = 0.5 s, T = 1 s: sqrt((1/1) * (0 + 25 + 1) * 0.5)
    err = np.array([[0.0, 0.0], [3.0, 4.0], [1.0, 0.0]])
    assert l2t(err, dt=0.5) == pytest.approx(np.sqrt(13.0))
    assert l2t(err, dt=0.5, duration=2.0) == pytest.approx(np.sqrt(6.5))


def test_l2t_batch_matches_single():
    rng = np.random.default_rng(0)
    err = rng.normal(size=(101, 3, 2))
    batch = l2t(err)
    assert batch.shape == (3,)
    for i in range(3):
        assert batch[i] == pytest.approx(l2t(err[:, i]))


def test_peaks_in_deg_s():
    err = np.array([[0.0, -np.pi], [np.pi / 180, 0.5]])
    np.testing.assert_allclose(peak_error_deg_s(err), [1.0, 180.0])
    assert peak_error_deg_s(np.zeros((5, 4, 2))).shape == (4, 2)


def test_improvement_percent():
    assert improvement_percent(2.0, 1.5) == pytest.approx(25.0)
    assert improvement_percent(1.0, 1.2) == pytest.approx(-20.0)
    with pytest.raises(ValueError):
        improvement_percent(0.0, 1.0)


@pytest.mark.parametrize("bad", [np.zeros((4, 3)), np.zeros((0, 2)), np.array([[np.nan, 0.0]])])
def test_metric_rejects_bad_input(bad):
    with pytest.raises(ValueError):
        l2t(bad)


def test_the_smoothed_velocity_is_the_exact_slope_of_a_cubic_at_the_window_centre():
    from dahl_gym.metrics import smoothed_velocity

    t = np.arange(200) * 1e-3
    q = np.stack([1.0 + 2.0 * t - 3.0 * t**2 + 4.0 * t**3, -t], axis=1)  # (200, 2) rad
    v = smoothed_velocity(q, 1e-3, window=21)
    assert v.shape == (180, 2)
    np.testing.assert_allclose(v[:, 0], 2.0 - 6.0 * t[10:-10] + 12.0 * t[10:-10] ** 2, atol=1e-9)
    np.testing.assert_allclose(v[:, 1], -1.0, atol=1e-9)
    with pytest.raises(ValueError, match="odd"):
        smoothed_velocity(q, 1e-3, window=20)
    with pytest.raises(ValueError, match="at least 21 samples"):
        smoothed_velocity(q[:10], 1e-3)


def test_the_arm_score_follows_the_true_error_where_the_measured_velocity_is_noise(tmp_path):
    """On an arm whose measured velocity carries more noise than the error (0.03 rad/s), the
    ratio of two controllers' 1 ms measured L2_T is near 1 whatever their true ratio; the arm
    score (encoder positions, 21 ms zero-phase slope) keeps the true ratio."""
    from baselines import make_controller
    from dahl_gym.runner import run_trial

    path = tmp_path / "noisy.yaml"
    path.write_text("name: noisy\nbase: lab\nsensing:\n  velocity_noise: 0.03\n")
    trials = [run_trial(make_controller("pd-dahl+dob", **kw), str(path), seed=3, duration=5.0)
              for kw in ({}, {"observer_bandwidth": 50.0, "filter_bandwidth": 50.0, "action_period": 10})]  # fmt: skip
    true = trials[0].l2t()[0] / trials[1].l2t()[0]
    arm = trials[0].arm_l2t()[0] / trials[1].arm_l2t()[0]
    measured = [np.sqrt(np.mean(tr.measured_velocity_error[1:, 0] ** 2)) for tr in trials]
    assert true < 0.8  # the tuned +dob is clearly better
    assert abs(arm / true - 1.0) < 0.1, (arm, true)
    assert measured[0] / measured[1] > true + 0.1  # the measured velocity hides it

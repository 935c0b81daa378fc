"""The reference preview (and the previous residual) in the residual observation: the
offsets' forms, alignment with the reference at the right future samples (held at the
end of the episode) in the env and in the deployed ResidualController, the layout."""

from __future__ import annotations

import numpy as np
import pytest

from agents import PolicyFileError, ResidualController
from agents.policy_io import NumpyPolicy
from baselines import make_controller
from dahl_gym.envs.core import ArmBatch, EnvConfig
from dahl_gym.envs.references import paper_reference
from dahl_gym.observation import OBS_CLIP, VELOCITY_SCALE, obs_size, preview_offsets
from dahl_gym.runner import run_trial

OFFSETS = [5, 10, 20, 40]


def _expected(table, k, offsets):
    """(w_d(k + m) - w_d(k)) / VELOCITY_SCALE per offset and joint, the table held at its end, float32."""
    last = table.shape[0] - 1
    k0 = min(k, last)
    rows = [
        np.clip((table[min(k + m, last)] - table[k0]) / VELOCITY_SCALE, -OBS_CLIP, OBS_CLIP)
        for m in offsets
    ]
    return np.concatenate(rows).astype(np.float32)


def test_preview_offsets_forms_and_errors():
    assert (
        preview_offsets(0, 10) == ()
        and preview_offsets(None, 10) == ()
        and preview_offsets([], 10) == ()
    )
    assert preview_offsets(4, 10) == (10, 20, 30, 40)
    assert preview_offsets(3, 5) == (5, 10, 15)
    assert preview_offsets([5, 10, 20, 40], 10) == (5, 10, 20, 40)
    assert preview_offsets([5.0, 10], 10) == (5, 10)
    for bad in (-1, True, "5", [0], [2.5], [5, -10], [float("nan")]):
        with pytest.raises(ValueError, match="preview"):
            preview_offsets(bad, 10)
    assert obs_size(True) == 16 and obs_size(True, True) == 18
    assert obs_size(True, True, (5, 10, 20, 40)) == 26 and obs_size(True, False, 3, True) == 24
    with pytest.raises(ValueError, match="preview is an option of the residual env"):
        EnvConfig.build("torque", preview=2)


@pytest.mark.parametrize("reference", ["paper", "family-heldout"])
@pytest.mark.parametrize("observe_disturbance", [False, True])
def test_env_preview_is_the_reference_at_future_samples_held_at_the_end(
    reference, observe_disturbance
):
    config = EnvConfig.build("residual", scenario="lab", baseline="pd-dahl", action_period=10, reference=reference,
                             duration=1.0, observe_disturbance=observe_disturbance, preview=OFFSETS,
                             observe_previous_action=True)  # fmt: skip
    start = 18 if observe_disturbance else 16
    assert config.obs_size == start + 2 * len(OFFSETS) + 2 and config.preview == tuple(OFFSETS)
    core = ArmBatch(config, 2)
    for i in range(len(core.rngs)):
        core.rngs[i] = np.random.default_rng(i)
    core.reset()
    tables = [core.ref_w[0 if core.ref_w.shape[0] == 1 else i] for i in range(2)]
    if reference == "paper":
        np.testing.assert_array_equal(tables[0], paper_reference(1.0, 0.001)[0])
    else:
        assert not np.array_equal(tables[0], tables[1])  # one reference per row
    rng = np.random.default_rng(0)
    step = 0
    seen = {}
    while True:
        k = step * 10
        seen[k] = core.obs.copy()
        for i in range(2):
            np.testing.assert_array_equal(
                core.obs[i, start : start + 8], _expected(tables[i], k, OFFSETS)
            )
            np.testing.assert_array_equal(
                core.obs[i, start + 8 :], (core.held[i] / core.scale).astype(np.float32)
            )
        if core.truncated.all():
            break
        core.step(rng.uniform(-1, 1, (2, 2)))
        step += 1
    assert step == 100 and core.k.tolist() == [1000, 1000]
    assert np.all(
        core.obs[:, start : start + 8] == 0
    )  # the end: every offset holds the last sample
    assert np.abs(core.obs[:, start + 8 :]).max() > 0.1  # the previous residual (the gate is off)
    # k = 990 (the last action): 20 and 40 ms ahead are past the end, held at sample 1000.
    for i in range(2):
        end = ((tables[i][1000] - tables[i][990]) / VELOCITY_SCALE).astype(np.float32)
        np.testing.assert_array_equal(seen[990][i, start + 4 : start + 8], np.tile(end, 2))
        near = ((tables[i][995] - tables[i][990]) / VELOCITY_SCALE).astype(np.float32)
        np.testing.assert_array_equal(seen[990][i, start : start + 2], near)


def _recording_controller(size, preview, previous=False, observe_disturbance=False):
    seen = []

    class Recorder(NumpyPolicy):
        def act(self, obs):
            seen.append(np.array(obs))
            return (0.5 * np.sin(3.0 * obs[:, [4, 11]] + obs[:, [0, 2]])).astype(np.float32)

    w = [np.zeros((4, size), np.float32), np.zeros((2, 4), np.float32)]
    b = [np.zeros(4, np.float32), np.zeros(2, np.float32)]
    meta = {"algo": "sac", "baseline": "pd-dahl", "baseline_gains": make_controller("pd-dahl").gains(), "action_period": 10,
            "residual_scale": 0.1, "torque_limit": [15.0, 4.0], "observe_disturbance": observe_disturbance,
            "residual_gate": 0.0, "preview": preview, "observe_previous_action": previous}  # fmt: skip
    return ResidualController(Recorder(w, b, "relu", "tanh", metadata=meta)), seen


@pytest.mark.parametrize("reference", ["paper", "family"])
def test_controller_preview_reads_the_trials_reference_ahead(reference):
    controller, seen = _recording_controller(16 + 8 + 2, OFFSETS, previous=True)
    if reference == "paper":
        table = paper_reference(1.0, 0.001)[0]
        trial = run_trial(controller, "lab", duration=1.0)
    else:
        from dahl_gym.envs.references import draw_reference

        table, wdot = draw_reference("family", np.random.default_rng(3), 1.0, 0.001, (15.0, 4.0))
        trial = run_trial(controller, "lab", duration=1.0, reference=(table, wdot))
    np.testing.assert_array_equal(trial.w_d[:, 0], table)
    del seen[0]  # run_trial's warm-up step (then a reset)
    assert len(seen) == 100
    held = np.zeros(2)
    for step, obs in enumerate(seen):
        k = 10 * step
        np.testing.assert_array_equal(obs[0, 16:24], _expected(table, k, OFFSETS))
        np.testing.assert_array_equal(obs[0, 6:8], (table[k] / VELOCITY_SCALE).astype(np.float32))
        if step:
            np.testing.assert_array_equal(
                obs[0, 24:], held.astype(np.float32)
            )  # the last period's residual
        held = np.clip(
            0.5 * np.sin(3.0 * obs[0, [4, 11]] + obs[0, [0, 2]]).astype(np.float32), -1, 1
        )
    # the last action (k = 990): 20 and 40 ms ahead are past the end, held at sample 1000
    np.testing.assert_array_equal(
        seen[-1][0, 20:24],
        np.tile((table[1000] - table[990]) / VELOCITY_SCALE, 2).astype(np.float32),
    )


def test_controller_without_a_reference_previews_the_paper_trajectory():
    controller, seen = _recording_controller(16 + 2 * 3, 3)
    assert controller.preview == (10, 20, 30)
    controller.reset(1)
    table = paper_reference(10.0, 0.001)[0]
    z = np.zeros((1, 2))
    for k in range(21):
        controller.step(table[k][None], z, z, z)
    assert len(seen) == 3
    for step, obs in enumerate(seen):
        np.testing.assert_array_equal(obs[0, 16:], _expected(table, 10 * step, (10, 20, 30)))


def test_controller_rejects_a_policy_whose_size_does_not_fit_its_preview():
    with pytest.raises(
        PolicyFileError, match="preview \\[5, 10, 20, 40\\] observes 24 entries, this one 16"
    ):
        _recording_controller(16, OFFSETS)
    with pytest.raises(PolicyFileError, match="preview offsets"):
        _recording_controller(18, [0.5])


def test_a_trained_run_with_preview_deploys_as_it_trained(tmp_path):
    """Export of a run trained with preview and observe_previous_action: the metadata carries
    them, and the deployed ResidualController's trial equals the env's deterministic episode."""
    pytest.importorskip("stable_baselines3")
    torch = pytest.importorskip("torch")
    from agents.training import ALGO_CLASSES, Trainer, load_run_policy, make_venv

    torch.set_num_threads(1)
    hp = {"n_envs": 2, "learning_starts": 50, "batch_size": 32, "buffer_size": 2000, "policy_kwargs.net_arch": [16, 16],
          "eval_freq": 1000, "eval_episodes": 1, "checkpoint_freq": 1000, "duration": 1.0, "preview": [5, 20, 40],
          "observe_previous_action": True}  # fmt: skip
    Trainer(out=tmp_path / "run", steps=300, seed=0, hp=hp, progress=False, quiet=True).run()
    policy = load_run_policy(tmp_path / "run", "final")
    assert (
        policy.metadata["preview"] == [5, 20, 40]
        and policy.metadata["observe_previous_action"] is True
    )
    assert (
        policy.obs_size == 18 + 6 + 2
    )  # the hyperparameter file's observe_disturbance, then preview, previous residual
    controller = ResidualController(policy)
    trial = run_trial(controller, "lab", duration=1.0)
    model = ALGO_CLASSES["sac"].load(tmp_path / "run" / "final_model.zip", device="cpu")
    env = {"duration": 1.0, "observe_disturbance": True, "residual_gate": policy.metadata["residual_gate"],
           "preview": [5, 20, 40], "observe_previous_action": True, "residual_scale": policy.metadata["residual_scale"]}  # fmt: skip
    venv = make_venv("pd-dahl", "lab", "paper", 1, env)
    venv.seed(0)
    obs, actions = venv.reset(), []
    while True:
        action = policy.act(obs)  # the export (= model.predict, tested elsewhere)
        actions.append(action)
        obs, _, dones, infos = venv.step(action)
        if dones[0]:
            break
    assert np.abs(np.concatenate(actions)).max() > 0  # trained away from the fresh policy's 0
    np.testing.assert_allclose(policy.act(np.zeros((1, 26), np.float32)), model.predict(np.zeros((1, 26), np.float32),
                               deterministic=True)[0], atol=1e-5)  # fmt: skip
    assert trial.l2t()[0] == infos[0]["l2t"]

"""NaN / inf in observations, rewards or losses stop training with an error naming the quantity and the step."""

import gymnasium as gym
import numpy as np
import optuna
import pytest
import torch as th

from sb3_diffrep import DiffRepSAC
from tests.helpers import tiny_kwargs


class _Corrupting(gym.Wrapper):
    """Pendulum whose observation or reward becomes NaN / inf from env step ``at`` on."""

    def __init__(self, what: str, at: int, value: float = np.nan):
        super().__init__(gym.make("Pendulum-v1"))
        self.what, self.at, self.value, self.t = what, at, value, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        if self.t >= self.at:
            if self.what == "observation":
                obs = obs.copy()
                obs[1] = self.value
            else:
                reward = self.value
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize("what, value", [("observation", np.nan), ("observation", np.inf), ("reward", np.nan)])
def test_non_finite_environment_output(what, value):
    model = DiffRepSAC("MlpPolicy", _Corrupting(what, at=150, value=value), seed=0, **tiny_kwargs())
    name = "next observation" if what == "observation" else what  # the first value that would be stored
    with pytest.raises(ValueError, match=rf"Non-finite {name} from the environment at env step 150 \(env index \[0\]\)"):
        model.learn(300)
    # nothing non-finite reached the buffer
    assert np.isfinite(model.replay_buffer.observations[: model.replay_buffer.pos]).all()
    assert np.isfinite(model.replay_buffer.rewards[: model.replay_buffer.pos]).all()


def test_check_can_be_turned_off():
    # No training (learning_starts not reached): the corrupted rewards are stored as they come.
    model = DiffRepSAC(
        "MlpPolicy", _Corrupting("reward", at=150), seed=0, check_finite=False, **tiny_kwargs(learning_starts=1000)
    )
    model.learn(160)
    assert np.isnan(model.replay_buffer.rewards[: model.replay_buffer.pos]).any()


def _tensors(model, path):
    target = model
    for part in path.split("."):
        target = getattr(target, part)
    tensors = [target] if isinstance(target, th.Tensor) else list(target.parameters())
    return [t.detach().clone() for t in tensors]


def _same(before, after):
    return all(
        th.equal(a, b) or (a.isnan().any() and th.equal(a.isnan(), b.isnan())) for a, b in zip(before, after, strict=True)
    )


@pytest.mark.parametrize(
    "module, loss, guarded",
    [
        ("representation.score_head", "score_loss", "representation.psi"),
        ("critic", "critic_loss", "critic"),
        ("actor", "actor output", "log_ent_coef"),
    ],
)
def test_non_finite_loss_names_the_loss_and_leaves_parameters_alone(module, loss, guarded):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs(representation_updates=1))
    model.learn(120)
    target = model.policy
    for part in module.split("."):
        target = getattr(target, part)
    with th.no_grad():
        next(target.parameters()).fill_(float("nan"))
    before = _tensors(model, guarded)
    with pytest.raises(ValueError, match=rf"Non-finite {loss} \(.*\) at gradient step \d+ \(env step 120\)"):
        model.train(gradient_steps=1, batch_size=32)
    # the parameters the failing loss trains were not stepped with it
    assert _same(before, _tensors(model, guarded))


def test_validation_of_check_finite():
    with pytest.raises(ValueError, match="check_finite"):
        DiffRepSAC("MlpPolicy", "Pendulum-v1", check_finite="yes")


def test_zoo_optimize_prunes_a_non_finite_trial(tmp_path, monkeypatch):
    """rl-zoo turns a ValueError during a trial into a pruned trial, so a NaN env does not kill the search."""
    from sb3_diffrep.zoo import ALGO_NAME, main

    if "NaNPendulum-v0" not in gym.registry:
        gym.register("NaNPendulum-v0", entry_point=lambda: _Corrupting("reward", at=60), max_episode_steps=200)
    monkeypatch.chdir(tmp_path)
    storage = tmp_path / "study.log"
    args = ["train", "--algo", ALGO_NAME, "--env", "NaNPendulum-v0", "-f", "logs", "-n", "120", "-optimize"]
    args += ["--n-trials", "1", "--n-evaluations", "1", "--no-optim-plots", "--storage", str(storage), "--study-name", "nan"]
    args += ["-conf", "sb3_diffrep_test_conf", "-params", "learning_starts:50", "batch_size:16"]
    # Every trial is pruned, so the zoo's closing report has no best trial to show: that is its own ValueError.
    with pytest.raises(ValueError, match="No trials are completed"):
        main(args)
    study = optuna.load_study(
        study_name="nan", storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage)))
    )
    assert [trial.state for trial in study.trials] == [optuna.trial.TrialState.PRUNED]

"""Save/load of the model, the policy alone and the replay buffer."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.env_util import make_vec_env

from sb3_diffrep import DiffRepCrossQ, DiffRepSAC, DiffRepTD3
from sb3_diffrep.diffrep_sac import DiffRepSACPolicy
from tests.helpers import flatten, tiny_kwargs

DATA = Path(__file__).parent / "data"

OPTIONS = [
    dict(),
    dict(psi_target_mode="ema", reward_coef=0.1, ucb_coef=0.1, ent_coef=0.05),
    dict(variant="spectral2025", n_noise_levels=None, policy_kwargs=dict(score_model="energy")),
]


def _assert_same_state(params_a: dict, params_b: dict) -> None:
    assert params_a.keys() == params_b.keys()
    for name in params_a:
        flat_a = flatten(params_a[name])
        flat_b = flatten(params_b[name])
        assert flat_a.keys() == flat_b.keys(), name
        for key in flat_a:
            if isinstance(flat_a[key], th.Tensor):
                assert th.equal(flat_a[key].cpu(), flat_b[key].cpu()), f"{name}.{key}"
            else:
                assert flat_a[key] == flat_b[key], f"{name}.{key}"


@pytest.mark.parametrize("options", OPTIONS)
def test_save_load_roundtrip(tmp_path, options):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs(**options))
    model.learn(200)
    params = model.get_parameters()
    # every optimizer is saved, the representation's included
    assert {"policy", "actor.optimizer", "critic.optimizer", "representation.optimizer"} <= params.keys()
    assert len(params["representation.optimizer"]["state"]) > 0
    if options.get("ucb_coef"):
        assert "ucb_bonus" in params
    observations = np.array([model.observation_space.sample() for _ in range(8)])
    actions, _ = model.predict(observations, deterministic=True)
    model.save(tmp_path / "model.zip")

    for kwargs in [dict(), dict(env=make_vec_env("Pendulum-v1", n_envs=1)), dict(env="Pendulum-v1"), dict(device="cpu")]:
        loaded = DiffRepSAC.load(tmp_path / "model.zip", **kwargs)
        _assert_same_state(params, loaded.get_parameters())
        np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], actions)
        assert (
            loaded.representation_updates == model.representation_updates
            and loaded.diffusion_schedule.n_levels == model.diffusion_schedule.n_levels
        )
        assert loaded.critic.psi is (loaded.psi_target if model.psi_target_mode == "ema" else loaded.representation.psi)

    # continue training after load
    loaded = DiffRepSAC.load(tmp_path / "model.zip", env=gym.make("Pendulum-v1"))
    loaded.learn(150, reset_num_timesteps=False)
    assert loaded.num_timesteps == 350
    assert not th.equal(
        next(loaded.representation.psi.parameters()).detach(), next(model.representation.psi.parameters()).detach()
    )


def test_get_set_parameters_errors_and_changes():
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs())
    params = model.get_parameters()
    with pytest.raises(ValueError):
        model.set_parameters({"not_an_object": {}}, exact_match=False)
    with pytest.raises(ValueError):
        model.set_parameters({"policy": params["policy"]}, exact_match=True)  # optimizers missing
    randomized = {k: (v.clone().normal_() if isinstance(v, th.Tensor) else v) for k, v in params["policy"].items()}
    model.set_parameters({"policy": randomized}, exact_match=False)
    key = next(k for k in randomized if "representation.psi" in k)
    assert th.equal(model.policy.state_dict()[key], randomized[key])


def test_save_load_replay_buffer(tmp_path):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs())
    model.learn(150)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    old = model.replay_buffer
    model.load_replay_buffer(tmp_path / "buffer.pkl")
    assert model.replay_buffer.size() == old.size() == 150
    for attr in ["observations", "actions", "rewards", "next_observations", "dones"]:
        np.testing.assert_array_equal(getattr(model.replay_buffer, attr), getattr(old, attr))
    model.learn(50, reset_num_timesteps=False)
    assert model.replay_buffer.size() == 200


def test_set_env():
    model = DiffRepSAC("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=1), seed=0, **tiny_kwargs())
    model.learn(120)
    model.set_env(make_vec_env("Pendulum-v1", n_envs=1, seed=3))
    model.learn(50, reset_num_timesteps=False)
    model.set_env(gym.make("Pendulum-v1"))
    model.learn(50, reset_num_timesteps=False)
    assert model.num_timesteps == 220
    with pytest.raises(ValueError):
        model.set_env(gym.make("MountainCarContinuous-v0"))  # other observation space


@pytest.mark.parametrize("options", OPTIONS)
def test_policy_save_load(tmp_path, options):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs(**options))
    model.learn(150)
    observations = np.array([model.observation_space.sample() for _ in range(8)])
    actions, _ = model.policy.predict(observations, deterministic=True)
    obs_t = th.as_tensor(observations)
    act_t = th.as_tensor(actions)
    q_values = [q.detach() for q in model.critic(obs_t, act_t)]
    model.policy.save(tmp_path / "policy.pkl")
    loaded = DiffRepSACPolicy.load(tmp_path / "policy.pkl")
    assert loaded.state_dict().keys() == model.policy.state_dict().keys()
    for key, value in model.policy.state_dict().items():
        assert th.equal(value, loaded.state_dict()[key]), key
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], actions)
    for q, q_loaded in zip(q_values, loaded.critic(obs_t, act_t), strict=True):
        th.testing.assert_close(q, q_loaded.detach(), rtol=0, atol=0)
    # the constructor parameters describe the policy completely
    data = model.policy._get_constructor_parameters()
    rebuilt = DiffRepSACPolicy(**data)
    assert rebuilt.state_dict().keys() == model.policy.state_dict().keys()
    assert rebuilt.psi_target_mode == model.policy.psi_target_mode and rebuilt.reward_head == model.policy.reward_head


# --- issue #39: a file saved by another algorithm is refused up front -------------------------------------------------


class _UserPolicy(DiffRepSACPolicy):
    """A user's subclass of DiffRepSAC's policy (module level: saved by reference)."""


class _UserSAC(DiffRepSAC):
    """A user's subclass of DiffRepSAC, with its policies."""


def _saved(algorithm, tmp_path, policy="MlpPolicy") -> Path:
    """:return: The file of a tiny untrained model of ``algorithm`` on Pendulum-v1"""
    kwargs = tiny_kwargs() if hasattr(algorithm, "representation_learner") else dict(policy_kwargs=dict(net_arch=[8]))
    path = tmp_path / f"{algorithm.__name__}_{getattr(policy, '__name__', policy)}.zip"
    algorithm(policy, "Pendulum-v1", learning_starts=10, **kwargs).save(path)
    return path


@pytest.mark.parametrize(
    "saved_by, loader, policy",
    [
        (DiffRepSAC, DiffRepTD3, "DiffRepSACPolicy"),
        (DiffRepTD3, DiffRepSAC, "DiffRepTD3Policy"),
        (DiffRepSAC, DiffRepCrossQ, "DiffRepSACPolicy"),
        (DiffRepCrossQ, DiffRepTD3, "DiffRepCrossQPolicy"),
        (SAC, DiffRepSAC, "SACPolicy"),
        (TD3, DiffRepTD3, "TD3Policy"),
    ],
)
def test_a_model_saved_by_another_algorithm_is_refused_naming_both(saved_by, loader, policy, tmp_path):
    # DiffRepTD3.load(a DiffRepSAC file) failed deep inside (AttributeError: no actor_target); the saved policy class
    # tells the algorithm it belongs to
    path = _saved(saved_by, tmp_path)
    name = saved_by.__name__
    message = rf"^{loader.__name__} cannot use the policy class .*\.{policy}, the policy of {name} \(.*{name}\.load\)"
    for env in (None, "Pendulum-v1"):
        with pytest.raises(ValueError, match=message):
            loader.load(path, env=env)


def test_a_file_of_0_2_is_refused_by_another_algorithm():
    # the case, on the model saved by 0.2.0 (tests/data); it still loads with its own class (test_soundness)
    with pytest.raises(ValueError, match=r"^DiffRepTD3 cannot use .*DiffRepSACPolicy, the policy of DiffRepSAC"):
        DiffRepTD3.load(DATA / "diffrep_sac_0.2.0_pendulum.zip")
    with pytest.raises(ValueError, match=r"^DiffRepSAC cannot use .*DiffRepCrossQPolicy, the policy of DiffRepCrossQ"):
        DiffRepSAC.load(DATA / "diffrep_crossq_0.2.0_pendulum.zip")
    for algorithm, name in [(DiffRepSAC, "diffrep_sac_0.2.0_pendulum"), (DiffRepCrossQ, "diffrep_crossq_0.2.0_pendulum")]:
        assert type(algorithm.load(DATA / f"{name}.zip").policy).__name__ == f"{algorithm.__name__}Policy"


def test_subclasses_of_the_algorithm_and_of_its_policy_still_load(tmp_path):
    observation = np.zeros((1, 3), np.float32)
    for saved_by, loader, policy in [
        (DiffRepSAC, _UserSAC, "MlpPolicy"),  # a subclass of the algorithm loads its parent's file
        (_UserSAC, DiffRepSAC, "MlpPolicy"),  # and the other way round (the same policy)
        (DiffRepSAC, DiffRepSAC, _UserPolicy),  # a user's policy subclass
    ]:
        path = _saved(saved_by, tmp_path, policy)
        loaded = loader.load(path, env="Pendulum-v1")
        assert type(loaded) is loader and type(loaded.policy) is (policy if isinstance(policy, type) else DiffRepSACPolicy)
        loaded.predict(observation, deterministic=True)

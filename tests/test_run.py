"""DiffRepSAC runs with every SAC argument and every Diff-SR option."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.distributions import StateDependentNoiseDistribution
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_diffrep import DiffRepCrossQ, DiffRepSAC, DiffRepTD3
from sb3_diffrep.diffrep_sac import VARIANTS
from tests.helpers import tiny_kwargs


def test_quick_start_and_logger_keys():
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs())
    model.learn(200)
    logged = model.logger.name_to_value
    for key in ["train/score_loss", "train/critic_loss", "train/actor_loss", "train/ent_coef", "train/representation_lr"]:
        assert key in logged, key
    assert np.isfinite(logged["train/score_loss"])
    assert model._n_updates == 200 - 100


@pytest.mark.parametrize("n_critics", [1, 3])
def test_n_critics(n_critics):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs(policy_kwargs=dict(n_critics=n_critics)))
    model.learn(150)
    obs = model.policy.obs_to_tensor(model.env.reset())[0]
    q_values = model.critic(obs, model.actor(obs))
    assert isinstance(q_values, tuple) and len(q_values) == n_critics
    assert all(q.shape == (1, 1) for q in q_values)


@pytest.mark.parametrize("train_freq", [4, (1, "episode"), (3, "step")])
def test_train_freq(train_freq):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", train_freq=train_freq, gradient_steps=1, seed=0, **tiny_kwargs())
    model.learn(400)
    assert model._n_updates > 0


@pytest.mark.parametrize("train_freq", [1, 3])
def test_multi_env_gradient_steps_minus_one(train_freq):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = DiffRepSAC("MlpPolicy", env, train_freq=train_freq, gradient_steps=-1, seed=0, **tiny_kwargs())
    model.learn(160)
    # gradient_steps=-1 performs as many updates as transitions collected in the last rollout
    assert model.logger.name_to_value["train/n_updates"] > 0
    assert model._n_updates % (train_freq * 2) == 0


def test_vec_normalize_callbacks_tensorboard_progress_bar(tmp_path):
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0), norm_obs=True, norm_reward=True)
    eval_env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=1), training=False, norm_reward=False)
    callbacks = [
        EvalCallback(eval_env, eval_freq=100, n_eval_episodes=1, log_path=str(tmp_path / "eval")),
        CheckpointCallback(save_freq=100, save_path=str(tmp_path / "ckpt")),
    ]
    model = DiffRepSAC("MlpPolicy", env, tensorboard_log=str(tmp_path / "tb"), seed=0, **tiny_kwargs())
    model.learn(250, callback=callbacks, progress_bar=True)
    assert (tmp_path / "eval" / "evaluations.npz").exists()
    assert len(list((tmp_path / "ckpt").glob("*.zip"))) >= 2
    event_files = list((tmp_path / "tb").rglob("events.out.tfevents.*"))
    assert event_files and event_files[0].parent.name.startswith("DiffRepSAC")
    mean_reward, _ = evaluate_policy(model, eval_env, n_eval_episodes=1)
    assert np.isfinite(mean_reward)


class _RecordNoise(BaseCallback):
    """Record gSDE's exploration matrix at every env step (the one the step's action was sampled with)."""

    def __init__(self) -> None:
        super().__init__()
        self.matrices: list[th.Tensor] = []

    def _on_step(self) -> bool:
        self.matrices.append(self.model.actor.action_dist.exploration_mat.clone())
        return True


def test_use_sde():
    model = DiffRepSAC(
        "MlpPolicy", "Pendulum-v1", use_sde=True, sde_sample_freq=4, train_freq=8, seed=0, **tiny_kwargs(learning_starts=96)
    )
    assert isinstance(model.actor.action_dist, StateDependentNoiseDistribution)
    log_std = model.actor.log_std.detach().clone()  # gSDE's parameter (without gSDE it is a layer's output)

    # the same noise matrix gives the same action for the same observation, a new one another action
    observations = np.array([model.observation_space.sample() for _ in range(3)])
    model.policy.reset_noise()
    first, _ = model.predict(observations, deterministic=False)
    np.testing.assert_array_equal(model.predict(observations, deterministic=False)[0], first)
    assert not np.allclose(first, model.predict(observations, deterministic=True)[0])
    model.policy.reset_noise()
    assert not np.allclose(model.predict(observations, deterministic=False)[0], first)

    # during learn: a new matrix every sde_sample_freq=4 steps (rollouts of 8 steps), kept in between
    callback = _RecordNoise()
    model.learn(200, callback=callback)
    matrices = callback.matrices
    assert len(matrices) == 200
    for step in range(1, 200):
        assert th.equal(matrices[step], matrices[step - 1]) == (step % 4 != 0), step
    assert model._n_updates > 0 and np.isfinite(model.logger.name_to_value["train/actor_loss"])
    assert not th.equal(model.actor.log_std.detach(), log_std)  # the actor's gSDE parameters are trained


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_variants_run(variant):
    # The reference configurations with tiny networks (their full sizes are tested for construction below).
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", variant=variant, seed=0, **tiny_kwargs(n_noise_levels=None))
    model.learn(150)
    assert np.isfinite(model.logger.name_to_value["train/score_loss"])


def test_variant_settings_and_overrides():
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", variant="spectral2025", _init_setup_model=True, learning_starts=10)
    assert model.diffusion_schedule.n_levels == 50 and model.score_target == "epsilon" and model.reward_coef == 0.1
    assert model.psi_target is not None and model.critic.psi is model.psi_target
    assert model.representation.reward_head is not None
    assert model.policy.layer_norm and model.policy.rff_kind == "sincos" and model.policy.psi_dim == 512
    model = DiffRepSAC(
        "MlpPolicy", "Pendulum-v1", variant="neurips2024", representation_updates=1, policy_kwargs=dict(psi_dim=32)
    )
    assert model.representation_updates == 1 and model.policy.psi_dim == 32
    assert model.noise_schedule == "beta_cdf" and model.noise_scale == 0.449 and model.exploration_epsilon == 0.01
    assert model.psi_target is None and model.critic.psi is model.representation.psi is model.critic_target.psi


@pytest.mark.parametrize(
    "options",
    [
        dict(reward_coef=0.5),
        dict(ortho_coef=0.1),
        dict(ucb_coef=0.1, ucb_update_interval=3),
        dict(psi_target_mode="ema_next"),
        dict(psi_target_mode="ema", psi_tau=0.01),
        dict(critic_trains_psi=True),
        dict(exploration_epsilon=0.5),
        dict(representation_updates=0),
        dict(noise_schedule="cosine", score_target="epsilon"),
        dict(noise_schedule="vp", policy_kwargs=dict(score_model="energy", noise_embedding="sinusoidal")),
        dict(policy_kwargs=dict(rff_kind="sincos", layer_norm=True, critic_net_arch=[16, 16])),
        dict(temperature_loss="alpha", critic_loss_coef=1.0, policy_kwargs=dict(actor_ortho_init=True, actor_layer_norm=True)),
        dict(policy_kwargs=dict(actor_log_std_bounds=(-5.0, 2.0), psi_input_embedding=8)),
        dict(ent_coef=0.1, target_update_interval=2),
    ],
)
def test_options_run(options):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs(**options))
    model.learn(150)
    logged = model.logger.name_to_value
    assert np.isfinite(logged["train/critic_loss"])
    if options.get("reward_coef"):
        assert "train/reward_loss" in logged
    if options.get("ortho_coef"):
        assert "train/ortho_loss" in logged
    if options.get("ucb_coef"):
        assert logged["train/ucb_bonus"] > 0
    if options.get("representation_updates") == 0:
        assert "train/score_loss" not in logged


def test_exploration_epsilon_replaces_actions():
    env = DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 4)
    model = DiffRepSAC("MlpPolicy", env, exploration_epsilon=1.0, seed=0, **tiny_kwargs(learning_starts=0))
    model._setup_learn(10)
    # With ε = 1 every action is uniform: deterministic predictions are not reproduced
    actions = np.concatenate([model._sample_action(0, None, n_envs=4)[1] for _ in range(50)])
    deterministic = model.policy.scale_action(model.predict(model._last_obs, deterministic=True)[0])
    assert actions.shape == (200, 1) and np.all(np.abs(actions) <= 1)
    assert actions.std() > 0.4  # uniform on [-1, 1] has std 0.577
    assert not np.allclose(actions[:4], deterministic)


def test_library_defaults():
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", tau=0.02, policy_kwargs=dict(psi_dim=8))
    assert (model.representation_updates, model.representation_lr, model.reward_coef) == (1, 3e-4, 0.1)
    assert model.noise_schedule == "beta_cdf" and model.noise_scale == 0.449 and model.score_target == "score"
    assert model.psi_tau == 0.02  # follows tau unless set
    assert model.exploration_epsilon == 0.0 and model.psi_target_mode == "online" and not model.critic_trains_psi
    assert model.representation.reward_head is not None and model.check_finite


@pytest.mark.parametrize("algorithm", [DiffRepSAC, DiffRepCrossQ, DiffRepTD3])
def test_no_hidden_layers_is_a_linear_q_on_the_random_fourier_features(algorithm):
    # SB3's test_custom_offpolicy passes net_arch=[] (SAC accepts it): the actor has no hidden layer, and each Q head is
    # linear on RFF(ψ) (DiffRepCrossQ: batch-renormalised, then linear), the paper's linear Q
    model = algorithm("MlpPolicy", "Pendulum-v1", learning_starts=50, batch_size=16, policy_kwargs=dict(net_arch=[]))
    head = model.critic.q_networks[0]
    assert head.features_dim == head.rff.output_dim and len(head.hidden) == 0
    linear = [module for module in head.modules() if isinstance(module, th.nn.Linear) and module is not head.rff.frequencies]
    assert [(layer.in_features, layer.out_features) for layer in linear] == [(head.rff.output_dim, 1)]
    model.learn(100)
    assert model._n_updates > 0

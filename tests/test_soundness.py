"""Review fixes: user settings beat variants, targets get running statistics, what is stored is checked, one
optimizer per parameter, the named gradient steps, the variants' promises and loading models saved by 0.1."""

import inspect
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.utils import FloatSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from torch import nn

from sb3_diffrep import DiffRepCrossQ, DiffRepSAC, DiffRepTD3
from sb3_diffrep.benchmark import zoo_entry
from sb3_diffrep.diffrep_sac import DiffRepSACPolicy
from sb3_diffrep.common.algorithm import StepInputs
from sb3_diffrep.common.buffers import OneStepNStepReplayBuffer
from sb3_diffrep.common.torch_layers import TanhRescale
from tests.helpers import tiny_kwargs

DATA = Path(__file__).parent / "data"


def _widths(head) -> list[int]:
    return [layer.out_features for layer in head.hidden if isinstance(layer, nn.Linear)]


def _actor_widths(model) -> list[int]:
    return [layer.out_features for layer in model.actor.latent_pi if isinstance(layer, nn.Linear)]


# --- 1. what the user passes beats the variant ---------------------------------------------------------------------


def test_user_net_arch_beats_variant():
    policy_kwargs = dict(net_arch=dict(pi=[64, 64], qf=[48]))
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", variant="neurips2024", policy_kwargs=policy_kwargs)
    assert all(_widths(q_net) == [48] for q_net in model.critic.q_networks)
    assert _actor_widths(model) == [64, 64]
    assert _widths(model.representation.reward_head or model.critic.q_networks[0]) == [48]


def test_net_arch_list_sets_actor_and_critic_as_in_sac():
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(policy_kwargs=dict(net_arch=[24, 20], critic_net_arch=None)))
    assert _actor_widths(model) == [24, 20]
    assert all(_widths(q_net) == [24, 20] for q_net in model.critic.q_networks)
    # critic_net_arch beats net_arch; without net_arch the variant's critic stays
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(policy_kwargs=dict(net_arch=[24], critic_net_arch=[12])))
    assert _widths(model.critic.q_networks[0]) == [12]
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", variant="neurips2024", policy_kwargs=dict(rff_dim=32))
    assert _widths(model.critic.q_networks[0]) == [256] and _actor_widths(model) == [256, 256]


def test_user_policy_kwargs_and_arguments_beat_variant():
    model = DiffRepSAC(
        "MlpPolicy",
        "Pendulum-v1",
        variant="spectral2025",
        representation_updates=3,
        policy_kwargs=dict(psi_dim=16, rff_kind="sin", psi_target_mode="ema_next"),
    )
    assert (
        model.representation_updates == 3
        and model.psi_target_mode == "ema_next"
        and model.policy.psi_target_mode == "ema_next"
    )
    assert model.policy.psi_dim == 16 and model.policy.rff_kind == "sin"
    assert model.critic.psi is model.representation.psi  # ema_next: the critic reads the online ψ


def test_feature_dim_is_a_deprecated_alias_of_psi_dim():
    with pytest.warns(DeprecationWarning, match="psi_dim"):
        model = DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(policy_kwargs=dict(psi_dim=None, feature_dim=12)))
    assert model.representation.psi.psi_dim == 12


# --- 2. ψ̄ receives the running statistics of normalisation layers ------------------------------------------------


class _BatchNormExtractor(BaseFeaturesExtractor):
    def __init__(self, observation_space: spaces.Box) -> None:
        super().__init__(observation_space, features_dim=8)
        self.net = nn.Sequential(nn.Linear(observation_space.shape[0], 8), nn.BatchNorm1d(8))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.net(observations)


@pytest.mark.parametrize("psi_target_mode", ["ema_next", "ema"])
def test_psi_target_copies_running_statistics(psi_target_mode):
    model = DiffRepSAC(
        "MlpPolicy",
        "Pendulum-v1",
        psi_target_mode=psi_target_mode,
        **tiny_kwargs(policy_kwargs=dict(features_extractor_class=_BatchNormExtractor)),
    )
    model.learn(150)
    stats = {k: v for k, v in model.representation.psi.state_dict().items() if "running_" in k}
    target_stats = {k: v for k, v in model.psi_target.state_dict().items() if "running_" in k}
    assert stats and stats.keys() == target_stats.keys()
    assert not th.allclose(stats["features_extractor.net.1.running_mean"], th.zeros(8))  # statistics were updated
    for key in stats:
        assert th.equal(stats[key], target_stats[key]), key


# --- 3. check_finite sees what the buffer stores ---------------------------------------------------------------------


class _NaNTerminalEnv(gym.Env):
    """Truncates after 5 steps, the last observation (SB3 stores it as s′ from terminal_observation) is NaN."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, bad_value: float = np.nan, bad_step: int = 5) -> None:
        self.bad_value, self.bad_step, self.t = bad_value, bad_step, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        obs = np.full(2, self.bad_value if self.t == self.bad_step else 0.1 * self.t, np.float32)
        return obs, 0.0, False, self.t >= 5, {}


def test_non_finite_terminal_observation_is_not_stored():
    model = DiffRepSAC("MlpPolicy", DummyVecEnv([_NaNTerminalEnv, _NaNTerminalEnv]), **tiny_kwargs(learning_starts=50))
    with pytest.raises(ValueError, match=r"next observation.*terminal_observation.*env step 10 \(env index \[0, 1\]\)"):
        model.learn(20)
    assert model.replay_buffer.pos == 4  # the four finite transitions of each env, not the fifth


def test_non_finite_raw_observation_under_vec_normalize():
    # VecNormalize clips the normalised inf to 10; the buffer stores the raw inf, which the check must see.
    env = VecNormalize(DummyVecEnv([lambda: _NaNTerminalEnv(bad_value=np.inf, bad_step=3)]))
    model = DiffRepSAC("MlpPolicy", env, **tiny_kwargs(learning_starts=50))
    with pytest.raises(ValueError, match=r"Non-finite next observation.*env step 3 \(env index \[0\]\)"):
        model.learn(20)
    assert model.replay_buffer.pos == 2


# --- 4. n-step returns: the critic's target takes them, the score model one-step transitions of the same sample -----


@pytest.mark.parametrize("algorithm", [DiffRepSAC, DiffRepCrossQ, DiffRepTD3])
def test_n_step_returns_reach_the_critic_and_one_step_transitions_the_score_model(algorithm):
    kwargs = dict(learning_starts=100, batch_size=32, n_steps=3, policy_kwargs=dict(net_arch=[32]))
    model = algorithm("MlpPolicy", "Pendulum-v1", seed=0, **kwargs)
    model.learn(150)  # sb3-contrib's test_crossq case with n_steps=3 (and the same for DiffRepSAC)
    buffer = model.replay_buffer
    assert isinstance(buffer, OneStepNStepReplayBuffer) and buffer.n_steps == 3
    state = np.random.get_state()
    batch = buffer.sample(32)
    np.random.set_state(state)
    reference = NStepReplayBuffer._get_samples(buffer, np.random.randint(0, buffer.size(), size=32))
    for field in ("observations", "actions", "next_observations", "dones", "rewards", "discounts"):
        assert th.equal(getattr(batch, field), getattr(reference, field)), field  # the critic's: SB3's n-step sample
    np.random.set_state(state)
    indices = np.random.randint(0, buffer.size(), size=32)
    assert th.equal(batch.one_step_next_observations, buffer.to_torch(buffer.next_observations[indices, 0]))
    assert th.equal(batch.one_step_rewards, buffer.to_torch(buffer.rewards[indices, 0].reshape(-1, 1)))
    assert not th.equal(batch.next_observations, batch.one_step_next_observations)  # Pendulum: no episode end here
    diffused = []
    target = model.representation_learner.diffusion_target
    model.representation_learner.diffusion_target = lambda next_observations: diffused.append(next_observations) or target(
        next_observations
    )
    model.representation_learner.losses(batch)
    assert len(diffused) == 1 and diffused[0] is batch.one_step_next_observations


# --- 7, 8. one optimizer per parameter, the representation's learning rate ------------------------------------------


def _optimized(optimizer: th.optim.Optimizer) -> set[int]:
    return {id(param) for group in optimizer.param_groups for param in group["params"]}


@pytest.mark.parametrize("critic_trains_psi", [False, True])
def test_psi_has_one_optimizer(critic_trains_psi):
    model = DiffRepSAC(
        "MlpPolicy",
        "Pendulum-v1",
        critic_trains_psi=critic_trains_psi,
        representation_lr=1e-3,
        **tiny_kwargs(representation_updates=1),
    )
    optimizers = [model.actor.optimizer, model.critic.optimizer, model.representation.optimizer]
    for i, first in enumerate(optimizers):
        for second in optimizers[i + 1 :]:
            assert not _optimized(first) & _optimized(second)
    model.learn(130)
    psi_param = next(model.representation.psi.parameters())
    steps = int(model.representation.optimizer.state[psi_param]["step"])
    # one representation step per gradient step, plus one on the critic loss's gradient with critic_trains_psi
    assert steps == model._n_updates * (2 if critic_trains_psi else 1)
    score_param = next(model.representation.score_head.parameters())
    assert int(model.representation.optimizer.state[score_param]["step"]) == model._n_updates
    assert model.representation.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)


def test_standalone_policy_representation_lr():
    env = gym.make("Pendulum-v1")
    lr_schedule = FloatSchedule(1e-2)
    policy = DiffRepSACPolicy(env.observation_space, env.action_space, lr_schedule)
    assert policy.representation.optimizer.param_groups[0]["lr"] == pytest.approx(3e-4)
    assert policy.critic.optimizer.param_groups[0]["lr"] == pytest.approx(1e-2)
    policy = DiffRepSACPolicy(env.observation_space, env.action_space, lr_schedule, representation_lr=5e-5)
    assert policy.representation.optimizer.param_groups[0]["lr"] == pytest.approx(5e-5)
    rebuilt = DiffRepSACPolicy(**policy._get_constructor_parameters())
    assert rebuilt.representation.optimizer.param_groups[0]["lr"] == pytest.approx(5e-5)


def test_policy_kwargs_representation_lr_is_used_by_the_model():
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(policy_kwargs=dict(representation_lr=2e-3)))
    assert model.representation_lr == 2e-3
    assert model.representation.optimizer.param_groups[0]["lr"] == pytest.approx(2e-3)


# --- named gradient steps, each on its own ---------------------------------------------------------------------------


def _snapshot(module: nn.Module) -> list[th.Tensor]:
    return [param.detach().clone() for param in module.parameters()]


def _moved(before: list[th.Tensor], module: nn.Module) -> bool:
    return any(not th.equal(old, new) for old, new in zip(before, module.parameters(), strict=True))


@pytest.fixture
def warm_model():
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(learning_starts=100))
    model.learn(110)
    model.policy.set_training_mode(True)
    return model


def test_representation_step_moves_only_the_representation(warm_model):
    model = warm_model
    before = {name: _snapshot(module) for name, module in [("rep", model.representation), ("critic", model.critic)]}
    actor_before = _snapshot(model.actor)
    logs: dict[str, list[float]] = {"score_loss": [], "reward_loss": [], "psi_norm": []}
    batch = model._representation_step(32, logs, step=0)
    assert batch.observations.shape == (32, 3)
    assert len(logs["score_loss"]) == model.representation_updates and all(np.isfinite(logs["score_loss"]))
    assert _moved(before["rep"], model.representation)
    assert not _moved(before["critic"], model.critic) and not _moved(actor_before, model.actor)


def test_critic_and_actor_steps_move_only_their_networks(warm_model):
    model = warm_model
    batch = model.replay_buffer.sample(32)
    rep, critic, actor = _snapshot(model.representation), _snapshot(model.critic), _snapshot(model.actor)
    logs: dict[str, list[float]] = {"critic_loss": []}
    model._critic_step(batch, th.tensor(0.1), logs, step=0)
    assert len(logs["critic_loss"]) == 1
    assert _moved(critic, model.critic) and not _moved(rep, model.representation) and not _moved(actor, model.actor)
    critic = _snapshot(model.critic)
    actions_pi, log_prob = model.actor.action_log_prob(batch.observations)
    inputs = StepInputs(th.tensor(0.1), actions_pi, log_prob.reshape(-1, 1))
    model._actor_step(batch.observations, inputs, {"actor_loss": []}, step=0)
    assert _moved(actor, model.actor) and not _moved(critic, model.critic) and not _moved(rep, model.representation)


def test_update_targets_is_a_polyak_step(warm_model):
    model = warm_model
    for param in model.critic.parameters():
        param.data.add_(1.0)
    before = _snapshot(model.critic_target)
    model._update_targets()
    for old, new, online in zip(before, model.critic_target.parameters(), model.critic.parameters(), strict=True):
        assert th.allclose(new, (1 - model.tau) * old + model.tau * online)


# --- the variants' promises ------------------------------------------------------------------------------------------


def test_neurips2024_variant_matches_its_reference_code():
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", variant="neurips2024", learning_starts=10, batch_size=16)
    assert model.critic_loss_coef == 1.0 and model.temperature_loss == "alpha"
    assert isinstance(model.actor.log_std, nn.Sequential) and isinstance(model.actor.log_std[1], TanhRescale)
    log_std = model.actor.get_action_dist_params(th.randn(64, 3) * 100)[1]
    assert log_std.min() >= -5 and log_std.max() <= 2
    weight = model.actor.latent_pi[0].weight  # (256, 3): orthonormal columns
    assert th.allclose(weight.T @ weight, th.eye(3), atol=1e-5)
    assert all(th.all(layer.bias == 0) for layer in model.actor.modules() if isinstance(layer, nn.Linear))


def test_temperature_losses_differ_by_alpha():
    grads = {}
    for temperature_loss in ("log_alpha", "alpha"):
        model = DiffRepSAC("MlpPolicy", "Pendulum-v1", ent_coef="auto_0.3", temperature_loss=temperature_loss, **tiny_kwargs())
        log_prob = th.full((8, 1), -0.5)
        model.ent_coef_optimizer.step = lambda: None  # keep log α; read its gradient
        model._entropy_coefficient_step(log_prob, {"ent_coef": [], "ent_coef_loss": []})
        grads[temperature_loss] = model.log_ent_coef.grad.item()
    assert grads["alpha"] == pytest.approx(0.3 * grads["log_alpha"], rel=1e-5)


def test_spectral2025_variant_matches_its_reference_code():
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", variant="spectral2025", learning_starts=10, batch_size=16)
    assert any(isinstance(layer, nn.LayerNorm) for layer in model.actor.latent_pi)
    psi = model.representation.psi
    assert [layer.out_features for layer in psi.state_tower if isinstance(layer, nn.Linear)] == [256, 128]
    assert [layer.out_features for layer in psi.action_tower if isinstance(layer, nn.Linear)] == [256, 128]
    embedding = model.representation.score_head.noise_embedding
    half = 64
    assert th.allclose(embedding.frequencies, 10_000.0 ** (-th.arange(half) / half))
    model.learn(30)


def test_shipped_mujoco_entries_take_the_zoo_sac_loop():
    # since 0.2.0 the MuJoCo entries' SAC loop is rl_zoo3's SAC entry's (docs/results/standard.md), not the
    # 2024 reference code's (REFERENCE_SAC_KWARGS["neurips2024"], kept for the paper profile)
    entries = yaml.safe_load((Path(__file__).parents[1] / "sb3_diffrep" / "zoo_hyperparams" / "diffrep_sac.yml").read_text())
    defaults = inspect.signature(SAC.__init__).parameters
    for env_id in ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5"]:
        zoo = zoo_entry("sac", env_id)
        for key in ("learning_starts", "ent_coef", "target_update_interval", "batch_size"):
            assert entries[env_id][key] == zoo.get(key, defaults[key].default), (env_id, key)


# --- models saved by 0.1.0 -------------------------------------------------------------------------------------------


def test_load_model_saved_by_0_1():
    with pytest.warns(DeprecationWarning, match="feature_dim"):
        model = DiffRepSAC.load(DATA / "diffrep_sac_0.1.0_pendulum.zip", env="Pendulum-v1")
    assert model.noise_schedule == "vp" and model.diffusion_schedule.name == "vp"
    assert model.psi_target is not None and model.critic_loss_coef == 0.5
    obs = np.linspace(-1, 1, 9, dtype=np.float32).reshape(3, 3)
    actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, np.load(DATA / "diffrep_sac_0.1.0_pendulum_actions.npy"))
    q_values = th.cat(model.critic(th.as_tensor(obs), th.as_tensor(actions)), 1).detach().numpy()
    # float32 matrix products round differently on other CPUs (an EPYC gives 3e-8 off the saving machine's values)
    np.testing.assert_allclose(q_values, np.load(DATA / "diffrep_sac_0.1.0_pendulum_q.npy"), rtol=1e-5, atol=1e-6)
    model.learn(60, reset_num_timesteps=False)


@pytest.mark.parametrize(
    "name, algorithm", [("diffrep_sac_0.2.0_pendulum", DiffRepSAC), ("diffrep_crossq_0.2.0_pendulum", DiffRepCrossQ)]
)
def test_load_model_saved_by_0_2(name, algorithm):
    # saved by 0.2.0 before the core was restructured (#26): tiny networks, Pendulum-v1, 300 steps (DiffRepSAC with
    # psi_target_mode="ema_next" and critic_trains_psi=True); actions and Q values on fixed observations
    model = algorithm.load(DATA / f"{name}.zip", env="Pendulum-v1")
    obs = np.linspace(-1, 1, 9, dtype=np.float32).reshape(3, 3)
    actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(actions, np.load(DATA / f"{name}_actions.npy"), rtol=1e-5, atol=1e-6)
    model.policy.set_training_mode(False)
    q_values = th.cat(model.critic(th.as_tensor(obs), th.as_tensor(actions)), 1).detach().numpy()
    np.testing.assert_allclose(q_values, np.load(DATA / f"{name}_q.npy"), rtol=1e-5, atol=1e-6)  # CPU rounding
    # 0.2 saved the update count as feature_updates (2 for DiffRepSAC's fixture, 1 for DiffRepCrossQ's): read under
    # its name of today, the saved value over the default (1)
    assert model.representation_updates == (2 if algorithm is DiffRepSAC else 1) and "feature_updates" not in model.__dict__
    model.learn(60, reset_num_timesteps=False)
    # an override on load wins over the saved old name
    assert algorithm.load(DATA / f"{name}.zip", env="Pendulum-v1", representation_updates=3).representation_updates == 3


def test_policy_only_save_with_a_representation_lr_schedule(tmp_path):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", representation_lr=lambda progress: 1e-3 * progress, **tiny_kwargs())
    model.policy.save(tmp_path / "policy.pth")
    loaded = DiffRepSACPolicy.load(tmp_path / "policy.pth")
    assert loaded.representation_lr == pytest.approx(1e-3)
    obs = th.as_tensor(np.zeros((1, 3), np.float32))
    assert th.equal(loaded.actor(obs, deterministic=True), model.actor(obs, deterministic=True))


# --- 5. the representation objective's settings are read at every update, as in 0.2 -----------------------------------


@pytest.mark.parametrize("algorithm", [DiffRepSAC, DiffRepCrossQ, DiffRepTD3])
def test_loss_settings_set_on_a_live_model_take_effect(algorithm):
    # 0.2 read noise_scale, score_target and reward_coef from the model at every update; the learner must too
    model = algorithm("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs(reward_coef=0.1, learning_starts=50))
    model.learn(60)
    batch = model.replay_buffer.sample(16)

    def losses() -> dict[str, th.Tensor]:
        th.manual_seed(0)  # the same noise levels and noise at every call
        with th.no_grad():
            return model.representation_learner.losses(batch)

    before = losses()
    assert th.allclose(before["loss"], before["score_loss"] + 0.1 * before["reward_loss"])
    model.reward_coef = 0.5
    reweighted = losses()
    assert th.equal(reweighted["score_loss"], before["score_loss"])
    assert th.allclose(reweighted["loss"], reweighted["score_loss"] + 0.5 * reweighted["reward_loss"])
    model.score_target = "epsilon"
    assert not th.allclose(losses()["score_loss"], before["score_loss"])
    model.noise_scale = 1.0
    noisier = losses()
    assert model.diffusion_schedule.noise_scale == 1.0  # the perturbation (and model sampling) use the new σ too
    assert not th.allclose(noisier["score_loss"], reweighted["score_loss"])
    model.noise_scale = -1.0
    with pytest.raises(ValueError, match=r"noise_scale must be a finite float > 0, got -1\.0"):
        model.learn(10, reset_num_timesteps=False)

"""
Train/eval mode of DiffRepSAC's modules, and dropout and batch norm in a custom features extractor, checked as SB3's
own ``tests/test_train_eval_mode.py`` checks its algorithms: deterministic ``predict`` in eval mode, running
statistics updated by training only, target networks always in eval mode.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_diffrep import DiffRepSAC
from tests.helpers import tiny_kwargs


class BatchNormDropoutExtractor(BaseFeaturesExtractor):
    """Flatten, then ``Linear → BatchNorm1d → Dropout(0.5)``: both behave differently in train and eval mode."""

    def __init__(self, observation_space: gym.Space, features_dim: int = 16) -> None:
        super().__init__(observation_space, features_dim)
        self.net = nn.Sequential(
            nn.Flatten(),
            nn.Linear(get_flattened_obs_dim(observation_space), features_dim),
            nn.BatchNorm1d(features_dim),
            nn.Dropout(0.5),
        )

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.net(observations)


def _model(batch_norm: bool = True, **options) -> DiffRepSAC:
    policy_kwargs = dict(features_extractor_class=BatchNormDropoutExtractor) if batch_norm else {}
    return DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs(policy_kwargs=policy_kwargs, **options))


def _following(model: DiffRepSAC) -> dict[str, nn.Module]:
    """The modules whose mode follows ``policy.set_training_mode``."""
    representation = model.representation
    modules = dict(actor=model.actor, critic=model.critic, psi=representation.psi, score_head=representation.score_head)
    if representation.reward_head is not None:
        modules["reward_head"] = representation.reward_head
    return modules


def _targets(model: DiffRepSAC) -> dict[str, nn.Module]:
    """The target networks, always in eval mode."""
    return dict(critic_target=model.critic_target, **({} if model.psi_target is None else dict(psi_target=model.psi_target)))


def _assert_modes(model: DiffRepSAC, training: bool) -> None:
    for name, module in _following(model).items():
        wrong = [sub for sub, child in module.named_modules() if child.training != training]
        assert not wrong, f"{name}: {wrong} not in {'train' if training else 'eval'} mode"
    for name, module in _targets(model).items():
        assert not any(child.training for child in module.modules()), f"{name} is not in eval mode"


def _batch_norms(module: nn.Module) -> list[nn.BatchNorm1d]:
    return [child for child in module.modules() if isinstance(child, nn.BatchNorm1d)]


def _running_means(model: DiffRepSAC) -> dict[str, th.Tensor]:
    """The running means of every batch norm of the policy (actor's, ψ's and ψ̄'s extractors), by module name."""
    return {
        name: module.running_mean.clone()
        for name, module in model.policy.named_modules()
        if isinstance(module, nn.BatchNorm1d)
    }


def _psi_is_batched(model: DiffRepSAC) -> bool:
    """The one private name these tests read: whether ψ(s,a) and ψ(s′,a′) may share a forward pass."""
    return model._batch_psi


@pytest.mark.parametrize("psi_target_mode", ["online", "ema"])
def test_set_training_mode_switches_every_module(psi_target_mode):
    model = _model(psi_target_mode=psi_target_mode)
    assert (model.psi_target is not None) == (psi_target_mode == "ema")
    assert model.representation.reward_head is not None and _batch_norms(model.representation.psi)
    # repeated calls exercise the short-cut that skips the walk when nothing changes
    for training in [True, True, False, False, True, False, True]:
        model.policy.set_training_mode(training)
        _assert_modes(model, training)
        assert model.policy.training == training


@pytest.mark.parametrize("psi_target_mode", ["online", "ema"])
def test_modes_seen_by_every_forward_pass_over_learn_predict_learn(psi_target_mode):
    model = _model(psi_target_mode=psi_target_mode, train_freq=4, gradient_steps=2)
    # Record, for every forward pass of a policy module, whether it ran in train mode and inside model.train().
    in_train, seen = [False], []
    modules = {**_following(model), **_targets(model)}
    for name, module in modules.items():
        for child in module.modules():
            child.register_forward_pre_hook(lambda m, _, name=name: seen.append((name, m.training, in_train[0])))
    train = model.train

    def spy_train(*args, **kwargs):
        in_train[0] = True
        try:
            train(*args, **kwargs)
        finally:
            in_train[0] = False

    model.train = spy_train
    observations = np.array([model.observation_space.sample() for _ in range(4)])
    model.learn(150)
    model.predict(observations, deterministic=True)
    model.learn(60, reset_num_timesteps=False)
    model.predict(observations)
    model.learn(20, reset_num_timesteps=False)
    assert {name for name, _, training_step in seen if training_step} == set(modules)
    assert {name for name, _, training_step in seen if not training_step} == {"actor"}  # rollouts and predict
    targets = set(_targets(model))
    wrong = {(name, training, step) for name, training, step in seen if training != (step and name not in targets)}
    assert not wrong


def test_predict_is_deterministic_in_eval_mode_and_dropout_is_active_in_train_mode():
    model = _model()
    model.learn(150)
    statistics = _running_means(model)
    assert len(statistics) == 2  # actor's and ψ's extractors
    observations = model.get_env().reset()
    first, _ = model.predict(observations, deterministic=True)
    for _ in range(5):
        np.testing.assert_array_equal(model.predict(observations, deterministic=True)[0], first)
    assert all(th.equal(value, _running_means(model)[name]) for name, value in statistics.items())

    # ψ and the critic: deterministic in eval mode, dropout active in train mode (the mode reaches ψ's extractor)
    obs_tensor = model.policy.obs_to_tensor(np.array([model.observation_space.sample() for _ in range(8)]))[0]
    actions = th.zeros(8, 1)
    model.policy.set_training_mode(False)
    with th.no_grad():
        assert th.equal(model.critic(obs_tensor, actions)[0], model.critic(obs_tensor, actions)[0])
        model.policy.set_training_mode(True)
        assert not th.equal(model.representation.psi(obs_tensor, actions), model.representation.psi(obs_tensor, actions))
    model.policy.set_training_mode(False)


def test_batch_norm_statistics_are_updated_by_training_only():
    model = _model(learning_starts=100)
    before = _running_means(model)
    model.learn(100)  # warm-up only: rollouts are collected in eval mode
    after_rollouts = _running_means(model)
    assert all(th.equal(before[name], after_rollouts[name]) for name in before)
    model.learn(60, reset_num_timesteps=False)
    after_learn = _running_means(model)
    assert all(not th.equal(after_rollouts[name], after_learn[name]) for name in before), "learn updates every extractor"
    model.predict(np.array([model.observation_space.sample() for _ in range(16)]))
    assert all(th.equal(after_learn[name], value) for name, value in _running_means(model).items())


def test_psi_target_copies_the_running_statistics():
    # tau = 0: ψ̄'s parameters stay, but its running statistics are copied from ψ (as SB3 copies the critic's)
    model = _model(psi_target_mode="ema", psi_tau=0.0)
    (target_norm,) = _batch_norms(model.psi_target)
    (online_norm,) = _batch_norms(model.representation.psi)
    initial = target_norm.running_mean.clone()
    model.learn(150)
    assert not th.equal(target_norm.running_mean, initial)
    assert th.equal(target_norm.running_mean, online_norm.running_mean)
    assert th.equal(target_norm.running_var, online_norm.running_var)


def _record_psi_batches(model: DiffRepSAC) -> tuple[list[tuple[th.Tensor, th.Tensor]], list]:
    """Spy on ψ's forward passes (their inputs) and on the minibatches sampled from the replay buffer."""
    calls: list[tuple[th.Tensor, th.Tensor]] = []

    def record(_, args: tuple, kwargs: dict) -> None:
        observations, actions = [*args, *kwargs.values()]
        calls.append((observations, actions))

    model.representation.psi.register_forward_pre_hook(record, with_kwargs=True)
    samples: list = []
    sample = model.replay_buffer.sample

    def spy_sample(*args, **kwargs):
        samples.append(sample(*args, **kwargs))
        return samples[-1]

    model.replay_buffer.sample = spy_sample
    return calls, samples


def test_batch_norm_in_psi_gives_separate_forward_passes_for_current_and_next_pairs():
    batched = _model(batch_norm=False)
    model = _model()
    assert _psi_is_batched(batched) and not _psi_is_batched(model)
    for each in (batched, model):
        each.learn(110)
    # the model without batch norm sends (s, a) and (s′, a′) through ψ as one batch of 2 × 32
    calls, _ = _record_psi_batches(batched)
    batched.train(gradient_steps=1, batch_size=32)
    assert sorted(len(actions) for _, actions in calls) == [32, 32, 32, 64]  # 2 representation updates, critic, actor

    calls, samples = _record_psi_batches(model)
    model.train(gradient_steps=1, batch_size=32)
    assert sorted(len(actions) for _, actions in calls) == [32] * 5  # 2 representation updates, critic (2), actor
    data = samples[-1]  # the actor-critic minibatch

    def seen(observations: th.Tensor, actions: th.Tensor | None = None) -> bool:
        return any(th.equal(obs, observations) and (actions is None or th.equal(a, actions)) for obs, a in calls)

    assert seen(data.observations, data.actions) and seen(data.next_observations)  # ψ(s, a), then ψ(s′, a′)

    model.learn(200, reset_num_timesteps=False)
    logged = model.logger.name_to_value
    for key in ("train/score_loss", "train/critic_loss", "train/actor_loss", "train/reward_loss"):
        assert np.isfinite(logged[key]), key
    model.policy.set_training_mode(False)
    obs_tensor = model.policy.obs_to_tensor(np.array([model.observation_space.sample() for _ in range(8)]))[0]
    with th.no_grad():
        assert all(th.isfinite(q).all() for q in model.critic(obs_tensor, model.actor(obs_tensor)))


def _extractor_statistics(model: DiffRepSAC) -> dict[str, tuple[th.Tensor, th.Tensor]]:
    """``(bias, running_mean)`` of the batch norm in the features extractor of the actor, critic and critic target."""
    statistics = {}
    for name in ("actor", "critic", "critic_target"):
        (norm,) = _batch_norms(getattr(model, name).features_extractor)
        statistics[name] = (norm.bias.detach().clone(), norm.running_mean.clone())
    return statistics


@pytest.mark.parametrize("psi_target_mode", ["online", "ema_next", "ema"])
def test_critic_features_extractor_is_the_extractor_of_the_psi_it_reads(psi_target_mode):
    model = _model(psi_target_mode=psi_target_mode)
    reference = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs(psi_target_mode=psi_target_mode))
    for critic in (model.critic, model.critic_target):
        assert critic.features_extractor is critic.psi.features_extractor is not None
        # a reference only: the critic's parameters, state dict and optimizer hold its Q heads and nothing else
        assert not any("features_extractor" in key for key in critic.state_dict())
        assert [key for key in critic.state_dict()] == [key for key in reference.critic.state_dict()]
    head_parameters = {id(param) for param in model.critic.q_networks.parameters()}
    assert {id(param) for group in model.critic.optimizer.param_groups for param in group["params"]} == head_parameters
    online = model.representation.psi.features_extractor
    assert (model.critic.features_extractor is online) == (psi_target_mode != "ema")
    assert (model.critic_target.features_extractor is online) == (psi_target_mode == "online")
    with pytest.raises(ValueError, match="cannot be replaced"):
        model.critic.features_extractor = model.actor.features_extractor


def test_train_with_batch_norm_keeps_the_target_extractor_and_copies_its_statistics():
    # As SB3's test_sac_train_with_batch_norm: with tau = 0 the target's extractor (ψ̄'s) keeps its parameters, while
    # its running statistics follow the critic's (copied with τ = 1); the actor's and the critic's extractors train.
    model = _model(psi_target_mode="ema_next", tau=0.0, psi_tau=0.0)
    before = _extractor_statistics(model)
    model.learn(200)
    after = _extractor_statistics(model)
    for name in ("actor", "critic"):
        assert not th.isclose(before[name][0], after[name][0]).any(), f"{name} bias"
        assert not th.isclose(before[name][1], after[name][1]).any(), f"{name} running mean"
    assert th.equal(before["critic"][1], before["critic_target"][1])
    assert th.equal(before["critic_target"][0], after["critic_target"][0])
    assert th.equal(after["critic"][1], after["critic_target"][1])


@pytest.mark.parametrize("psi_target_mode", ["online", "ema_next"])
def test_collecting_rollouts_leaves_every_extractor_unchanged(psi_target_mode):
    # As SB3's test_offpolicy_collect_rollout_batch_norm: rollouts run the actor in eval mode (no gradient step).
    model = _model(psi_target_mode=psi_target_mode, learning_starts=10, gradient_steps=0)
    before = _extractor_statistics(model)
    model.learn(100)
    after = _extractor_statistics(model)
    for name in before:
        assert th.equal(before[name][0], after[name][0]) and th.equal(before[name][1], after[name][1]), name

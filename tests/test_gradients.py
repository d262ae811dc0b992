"""Gradient routing: what each update trains, and that ψ̄ is a real Polyak copy (no aliasing)."""

import pytest
import torch as th

from sb3_diffrep import DiffRepSAC
from tests.helpers import tiny_kwargs


def _params(module):
    return [p.detach().clone() for p in module.parameters()]


def _changed(before, module):
    return any(not th.equal(b, p) for b, p in zip(before, module.parameters(), strict=True))


def _model(**options):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs(**options))
    model.learn(120)  # fills the buffer past learning_starts
    return model


def test_representation_update_changes_psi_but_not_critic_or_actor():
    model = _model(representation_updates=1)
    psi, heads, actor = _params(model.representation.psi), _params(model.critic), _params(model.actor)
    score_head = _params(model.representation.score_head)
    losses = model.representation_learner.losses(model.replay_buffer.sample(32))
    model.representation.optimizer.zero_grad()
    losses["loss"].backward()
    model.representation.optimizer.step()
    assert _changed(psi, model.representation.psi) and _changed(score_head, model.representation.score_head)
    assert not _changed(heads, model.critic) and not _changed(actor, model.actor)


@pytest.mark.parametrize("critic_trains_psi", [False, True])
def test_critic_and_actor_updates_leave_psi_alone_by_default(critic_trains_psi):
    # representation_updates=0: train() only runs the SAC part, so any change of ψ comes from the critic or actor loss.
    model = _model(representation_updates=0, critic_trains_psi=critic_trains_psi)
    psi, heads, actor = _params(model.representation.psi), _params(model.critic), _params(model.actor)
    model.train(gradient_steps=3, batch_size=32)
    assert _changed(heads, model.critic) and _changed(actor, model.actor)
    assert _changed(psi, model.representation.psi) == critic_trains_psi


def test_actor_gradient_reaches_the_action_through_psi():
    model = _model()
    obs = th.as_tensor(model.replay_buffer.observations[:8, 0], dtype=th.float32)
    actions = th.zeros(8, 1, requires_grad=True)
    q_values = model.critic(obs, actions)
    q_values[0].sum().backward()
    assert actions.grad is not None and actions.grad.abs().sum() > 0


def test_online_mode_shares_one_psi():
    model = _model()
    assert model.psi_target is None
    assert model.critic.psi is model.critic_target.psi is model.representation.psi
    # ψ is not a parameter of the critic: the critic optimizer and the Polyak update cover the heads only
    critic_params = {id(p) for p in model.critic.parameters()}
    assert not critic_params & {id(p) for p in model.representation.psi.parameters()}
    assert not any(k.startswith("psi") for k in model.critic.state_dict())


@pytest.mark.parametrize("mode", ["ema_next", "ema"])
def test_psi_target_is_a_polyak_copy(mode):
    model = _model(psi_target_mode=mode, psi_tau=0.5, target_update_interval=1)
    psi, psi_target = model.representation.psi, model.psi_target
    assert psi_target is not None and psi_target is not psi
    assert {id(p) for p in psi.parameters()}.isdisjoint(id(p) for p in psi_target.parameters())
    assert model.critic_target.psi is psi_target
    assert (model.critic.psi is psi_target) == (mode == "ema")
    online_before, target_before = _params(psi), _params(psi_target)
    model.train(gradient_steps=1, batch_size=32)
    # ψ̄ ← (1 − τ) ψ̄ + τ ψ, with ψ already updated by this step's representation updates
    for old_target, new_target, new_online in zip(target_before, psi_target.parameters(), psi.parameters(), strict=True):
        th.testing.assert_close(new_target.detach(), 0.5 * old_target + 0.5 * new_online.detach())
    assert _changed(online_before, psi)
    assert not any(p.requires_grad for p in psi_target.parameters())


def test_target_update_interval_counts_over_the_run():
    model = _model(target_update_interval=2, representation_updates=0)
    start = model._n_updates
    snapshots = []
    for _ in range(4):
        before = _params(model.critic_target)
        model.train(gradient_steps=1, batch_size=32)
        snapshots.append(_changed(before, model.critic_target))
    expected = [(start + i) % 2 == 0 for i in range(4)]
    assert snapshots == expected


def test_representation_interval_counts_over_the_run():
    # ψ and the score head move only at every 2nd gradient step of the run; the critic and actor at every step.
    model = _model(representation_interval=2)
    start = model._n_updates
    moved = []
    for _ in range(4):
        psi, heads, actor = _params(model.representation), _params(model.critic), _params(model.actor)
        model.train(gradient_steps=1, batch_size=32)
        assert _changed(heads, model.critic) and _changed(actor, model.actor)
        moved.append(_changed(psi, model.representation))
    assert moved == [(start + i) % 2 == 0 for i in range(4)]


@pytest.mark.parametrize("options", [dict(), dict(psi_target_mode="ema"), dict(critic_trains_psi=True)])
def test_train_restores_requires_grad(options):
    # The actor loss freezes ψ and the heads for its backward pass; they must be trainable again afterwards.
    model = _model(**options)
    model.train(gradient_steps=2, batch_size=32)
    assert all(p.requires_grad for p in model.critic.parameters())
    assert all(p.requires_grad for p in model.representation.parameters())
    if model.psi_target is not None:
        assert not any(p.requires_grad for p in model.psi_target.parameters())


def test_frozen_actor_loss_gives_the_same_actor_gradient():
    from sb3_diffrep.common.algorithm import frozen as _frozen

    model = _model()
    obs = th.as_tensor(model.replay_buffer.observations[:16, 0], dtype=th.float32)

    def actor_gradient(freeze: bool) -> list[th.Tensor]:
        model.actor.zero_grad(set_to_none=True)
        th.manual_seed(1)
        actions, _ = model.actor.action_log_prob(obs)
        with _frozen([model.critic, model.critic.psi] if freeze else []):
            q_values = th.cat(model.critic(obs, actions), dim=1)
        q_values.min(dim=1).values.mean().backward()
        return [p.grad.clone() for p in model.actor.parameters() if p.grad is not None]

    unfrozen = actor_gradient(False)
    model.critic.zero_grad(set_to_none=True)
    model.representation.zero_grad(set_to_none=True)
    frozen = actor_gradient(True)
    assert len(frozen) == len(unfrozen) > 0
    for a, b in zip(frozen, unfrozen, strict=True):
        th.testing.assert_close(a, b)
    assert all(p.grad is None for p in model.critic.parameters())
    assert all(p.grad is None for p in model.representation.psi.parameters())


@pytest.mark.parametrize("mode", ["online", "ema_next"])
def test_batched_psi_forward_matches_separate_forwards(mode):
    model = _model(psi_target_mode=mode)
    data = model.replay_buffer.sample(32)
    next_actions = th.rand_like(data.actions) * 2 - 1
    psi, next_psi = model._critic_psi(data, next_actions)
    th.testing.assert_close(psi, model.critic.psi(data.observations, data.actions))
    th.testing.assert_close(next_psi, model.critic_target.psi(data.next_observations, next_actions))
    assert not psi.requires_grad and not next_psi.requires_grad


def test_parameters_frozen_by_the_user_stay_frozen():
    model = _model()
    model.representation.psi.net[0].requires_grad_(False)  # e.g. a pretrained first layer
    frozen = _params(model.representation.psi.net[0])
    model.train(gradient_steps=2, batch_size=32)
    assert not any(p.requires_grad for p in model.representation.psi.net[0].parameters())
    assert not _changed(frozen, model.representation.psi.net[0])

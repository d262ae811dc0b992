"""``share_features_extractor=True``: the actor reads ψ's features extractor (one image encoder), detached."""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import FakeImageEnv

from sb3_diffrep import DiffRepSAC
from sb3_diffrep.diffrep_sac.policies import DiffRepCnnPolicy
from tests.helpers import tiny_kwargs


def _model(share: bool = True, **options) -> DiffRepSAC:
    env = FakeImageEnv(action_dim=2, screen_height=36, screen_width=36, n_channels=1, discrete=False)
    kwargs = tiny_kwargs(**options)
    kwargs["policy_kwargs"].update(share_features_extractor=share, features_extractor_kwargs=dict(features_dim=8))
    return DiffRepSAC("CnnPolicy", env, buffer_size=300, seed=0, **kwargs)


def _optimized(optimizer: th.optim.Optimizer) -> set[int]:
    return {id(param) for group in optimizer.param_groups for param in group["params"]}


def _copy(module: th.nn.Module) -> list[th.Tensor]:
    return [param.detach().clone() for param in module.parameters()]


def _equal(first: list[th.Tensor], second) -> bool:
    return all(th.equal(a, b) for a, b in zip(first, second, strict=True))


@pytest.mark.parametrize("share", [True, False])
def test_one_encoder_read_by_actor_and_psi(share):
    model = _model(share)
    encoder = model.representation.psi.features_extractor
    assert model.critic.features_extractor is encoder
    assert (model.actor.features_extractor is encoder) == share
    assert model.policy.share_features_extractor == share and model.actor.detach_features == share
    encoder_parameters = {id(param) for param in encoder.parameters()}
    # trained by the representation optimizer only; the critic optimizer holds the Q heads only
    assert encoder_parameters <= _optimized(model.representation.optimizer)
    assert not encoder_parameters & (_optimized(model.actor.optimizer) | _optimized(model.critic.optimizer))
    own = {id(param) for name, param in model.actor.named_parameters() if "features_extractor" not in name}
    assert own <= _optimized(model.actor.optimizer)
    n_encoders = sum(type(module).__name__ == "NatureCNN" for module in model.policy.modules())
    assert n_encoders == (2 if share else 3)  # ψ's (+ the actor's), and the copy behind the latent target


def test_actor_loss_does_not_train_the_shared_encoder():
    model = _model(representation_updates=0).learn(110)
    encoder = model.representation.psi.features_extractor
    before, actor_head = _copy(encoder), _copy(model.actor.mu)
    model.train(gradient_steps=2, batch_size=16)  # no representation update: nothing else trains the encoder
    assert _equal(before, encoder.parameters())
    assert not _equal(actor_head, model.actor.mu.parameters())
    model.representation_updates = 1
    model.train(gradient_steps=1, batch_size=16)
    assert not _equal(before, encoder.parameters())  # the representation loss does


def test_training_mode_reaches_the_shared_encoder():
    model = _model()
    encoder = model.representation.psi.features_extractor
    for mode in (True, False, True):
        model.policy.set_training_mode(mode)
        assert all(module.training == mode for module in encoder.modules())


def test_targets_start_equal_and_follow_tau():
    # After SB3's test_features_extractor_target_net, with the target as DiffRepSAC defines it (the Q heads' copy)
    model = _model().learn(110)
    target = _copy(model.critic_target)
    critic = _copy(model.critic)
    model.tau = 0.0
    model.train(gradient_steps=1, batch_size=16)
    assert _equal(target, model.critic_target.parameters())
    assert not _equal(critic, model.critic.parameters())


def test_save_load_keeps_one_shared_encoder(tmp_path):
    model = _model().learn(120)
    observations = np.stack([model.observation_space.sample() for _ in range(4)])
    expected, _ = model.predict(observations, deterministic=True)
    model.save(tmp_path / "model.zip")
    loaded = DiffRepSAC.load(tmp_path / "model.zip", env=model.get_env())
    encoder = loaded.representation.psi.features_extractor
    assert loaded.actor.features_extractor is encoder and loaded.policy.share_features_extractor
    assert _equal(_copy(model.representation.psi.features_extractor), encoder.parameters())
    np.testing.assert_array_equal(loaded.predict(observations, deterministic=True)[0], expected)
    loaded.learn(20, reset_num_timesteps=False)  # the optimizers' states match their parameter lists

    model.policy.save(tmp_path / "policy.pt")
    policy = DiffRepCnnPolicy.load(tmp_path / "policy.pt")
    assert policy.share_features_extractor and policy.actor.features_extractor is policy.representation.psi.features_extractor
    np.testing.assert_array_equal(policy.predict(observations, deterministic=True)[0], expected)

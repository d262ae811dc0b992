"""Invalid settings fail at construction with an error naming the parameter."""

import re

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.buffers import NStepReplayBuffer
from gymnasium import spaces

from stable_baselines3.common.torch_layers import FlattenExtractor

from stable_baselines3.common.envs import FakeImageEnv

import sb3_diffrep
from sb3_diffrep import DiffRepCrossQ, DiffRepSAC, DiffRepTD3
from sb3_diffrep.common.diffusion_targets import make_diffusion_target
from sb3_diffrep.common.validation import check_supported
from sb3_diffrep.diffrep_crossq.policies import DiffRepCrossQPolicy
from sb3_diffrep.diffrep_sac.policies import DiffRepSACPolicy
from sb3_diffrep.diffrep_td3.policies import DiffRepTD3Policy
from tests.helpers import tiny_kwargs


class _DictObsEnv(gym.Env):
    observation_space = spaces.Dict({"a": spaces.Box(-1, 1, (2,))})
    action_space = spaces.Box(-1, 1, (1,))

    def reset(self, *, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


class _DiscreteObsEnv(_DictObsEnv):
    observation_space = spaces.Discrete(4)


class _OtherNStepBuffer(NStepReplayBuffer):
    """A user's n-step buffer: its samples carry no one-step transitions for the score model."""


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(representation_updates=-1), "representation_updates"),
        (dict(representation_updates=1.5), "representation_updates"),
        (dict(representation_interval=0), "representation_interval"),
        (dict(representation_interval=2.0), "representation_interval"),
        (dict(representation_lr=0.0), "representation_lr"),
        (dict(representation_lr=float("nan")), "representation_lr"),
        (dict(noise_schedule="exponential"), "noise_schedule"),
        (dict(n_noise_levels=0), "n_noise_levels"),
        (dict(noise_schedule="beta_cdf", n_noise_levels=2), "n_noise_levels"),
        (dict(noise_scale=0.0), "noise_scale"),
        (dict(score_target="x0"), "score_target"),
        (dict(reward_coef=-0.1), "reward_coef"),
        (dict(ortho_coef=-1.0), "ortho_coef"),
        (dict(ortho_coef=float("inf")), "ortho_coef"),
        (dict(ucb_coef=-1.0), "ucb_coef"),
        (dict(ucb_coef=0.1, ucb_regularization=0.0), "ucb_regularization"),
        (dict(ucb_coef=0.1, ucb_momentum=0.0), "ucb_momentum"),
        (dict(ucb_coef=0.1, ucb_update_interval=0), "ucb_update_interval"),
        (dict(psi_target_mode="target"), "psi_target_mode"),
        (dict(psi_tau=1.5), "psi_tau"),
        (dict(critic_trains_psi="yes"), "critic_trains_psi"),
        (dict(critic_trains_psi=True, psi_target_mode="ema"), "critic_trains_psi"),
        (dict(exploration_epsilon=1.1), "exploration_epsilon"),
        (dict(variant="neurips2023"), "variant"),
        (dict(policy_kwargs=dict(psi_dim=0)), "psi_dim"),
        (dict(policy_kwargs=dict(psi_dim=-3)), "psi_dim"),
        (dict(policy_kwargs=dict(psi_input_embedding=0)), "psi_input_embedding"),
        (dict(policy_kwargs=dict(psi_net_arch=[0])), "psi_net_arch"),
        (dict(policy_kwargs=dict(score_net_arch="big")), "score_net_arch"),
        (dict(policy_kwargs=dict(critic_net_arch=[-1])), "critic_net_arch"),
        (dict(policy_kwargs=dict(rff_dim=0)), "rff_dim"),
        (dict(policy_kwargs=dict(rff_kind="cos")), "rff_kind"),
        (dict(policy_kwargs=dict(n_critics=0)), "n_critics"),
        (dict(policy_kwargs=dict(score_model="mlp")), "score_model"),
        (dict(policy_kwargs=dict(noise_embedding="fourier")), "noise_embedding"),
        (dict(policy_kwargs=dict(share_features_extractor="yes")), "share_features_extractor"),
        (dict(psi_target_mode="online", policy_kwargs=dict(psi_target_mode="ema")), "psi_target_mode.*conflicts"),
        (dict(policy_kwargs=dict(psi_target_mode="target")), "psi_target_mode"),
        (dict(critic_loss_coef=0.0), "critic_loss_coef"),
        (dict(temperature_loss="alpha2"), "temperature_loss"),
        (dict(n_steps=3, replay_buffer_class=_OtherNStepBuffer), "cannot read one-step transitions"),
        (dict(use_sde=True, policy_kwargs=dict(actor_log_std_bounds=(-5, 2))), "actor_log_std_bounds"),
        (dict(check_finite=1), "check_finite"),
        (dict(encoder_tau=2.0), "encoder_tau"),
        (dict(policy_kwargs=dict(reward_head=False)), "reward_head"),
        (dict(reward_coef=0.0, policy_kwargs=dict(reward_head=True)), "reward_head"),
        # a truthy string built the LayerNorms ("False" included)
        (dict(policy_kwargs=dict(layer_norm="False")), r"policy_kwargs\['layer_norm'\] must be a bool, got 'False'"),
        (dict(policy_kwargs=dict(actor_layer_norm="no")), r"policy_kwargs\['actor_layer_norm'\] must be a bool"),
        (dict(policy_kwargs=dict(actor_ortho_init=1)), r"policy_kwargs\['actor_ortho_init'\] must be a bool"),
        # a zero failed at the first gradient step (a modulo by zero; an empty batch's NaN score loss)
        (dict(target_update_interval=0), "target_update_interval must be an int > 0, got 0"),
        (dict(batch_size=0), "batch_size must be an int > 0, got 0"),
    ],
)
def test_invalid_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(**kwargs))


@pytest.mark.parametrize(
    "algorithm, kwargs, match",
    [
        (DiffRepTD3, dict(policy_delay=0), "policy_delay must be an int > 0, got 0"),
        (DiffRepTD3, dict(batch_size=0), "batch_size must be an int > 0, got 0"),
        (DiffRepTD3, dict(policy_kwargs=dict(layer_norm=1)), r"policy_kwargs\['layer_norm'\] must be a bool"),
        (DiffRepCrossQ, dict(batch_size=0), "batch_size must be an int > 0, got 0"),
        (DiffRepCrossQ, dict(policy_delay=0), "policy_delay must be an int >= 1"),
    ],
)
def test_invalid_settings_of_the_other_algorithms(algorithm, kwargs, match):
    with pytest.raises(ValueError, match=match):
        algorithm("MlpPolicy", "Pendulum-v1", **tiny_kwargs(**kwargs))


def test_discrete_actions_rejected():
    with pytest.raises(ValueError, match=r"Box .*action"):
        DiffRepSAC("MlpPolicy", "CartPole-v1")


class _DictImageTargetEnv(_DictObsEnv):
    observation_space = spaces.Dict({"camera": spaces.Box(0, 255, (36, 36, 1), np.uint8), "state": spaces.Box(-1, 1, (2,))})


@pytest.mark.parametrize("space", [spaces.Discrete(4), spaces.MultiDiscrete([2, 3]), spaces.MultiBinary(4)])
def test_discrete_observation_spaces_accepted(space):
    env = _DiscreteObsEnv()
    env.observation_space = space
    model = DiffRepSAC("MlpPolicy", env, **tiny_kwargs())
    assert model.policy.diffusion_target.output_dim == spaces.flatdim(space)


@pytest.mark.parametrize(
    "space, what",
    [
        (spaces.Tuple([spaces.Discrete(2)]), "observation spaces"),
        (spaces.Dict({"a": spaces.Box(-1, 1, (2,)), "text": spaces.Text(4)}), "the Dict key 'text'"),
    ],
)
def test_unsupported_observation_spaces_rejected(space, what):
    # SB3 refuses these before the policy is built (its buffers cannot store them); the target names them too
    with pytest.raises(ValueError, match=rf"{what}.*Supported: vector Box, Discrete, MultiDiscrete and MultiBinary"):
        make_diffusion_target(space, FlattenExtractor(spaces.Box(-1, 1, (2,))))


def test_dict_observations_need_multi_input_policy():
    with pytest.raises(ValueError, match="MultiInputPolicy"):
        DiffRepSAC("MlpPolicy", _DictObsEnv())


@pytest.mark.parametrize(
    "policy_kwargs, match",
    [
        (dict(features_extractor_class=FlattenExtractor), r"image key 'camera' .* CombinedExtractor.*got FlattenExtractor"),
        (dict(diffusion_target_keys=["velocity"]), r"names \['velocity'\], which are not keys"),
        (dict(diffusion_target_keys=[]), "at least one key"),
    ],
)
def test_bad_dict_diffusion_targets(policy_kwargs, match):
    with pytest.raises(ValueError, match=match):
        DiffRepSAC("MultiInputPolicy", _DictImageTargetEnv(), **tiny_kwargs(policy_kwargs=policy_kwargs))


@pytest.mark.parametrize("stacked_frames, match", [(0, "int >= 1"), (2, "does not divide"), (True, "int >= 1")])
def test_bad_stacked_frames(stacked_frames, match):
    with pytest.raises(ValueError, match=match):
        DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(policy_kwargs=dict(stacked_frames=stacked_frames)))


def test_target_keys_need_a_dict_space():
    with pytest.raises(ValueError, match=r"diffusion_target_keys.*needs a Dict"):
        DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(policy_kwargs=dict(diffusion_target_keys=["observation"])))


def test_unknown_policy_alias():
    with pytest.raises(ValueError, match="RecurrentPolicy"):
        DiffRepSAC("RecurrentPolicy", "Pendulum-v1")


def test_valid_edge_values_accepted():
    kwargs = tiny_kwargs(representation_updates=0, exploration_epsilon=0.0, psi_target_mode="ema_next", psi_tau=1.0)
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", **kwargs)
    assert model.representation_updates == 0 and model.psi_tau == 1.0
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(representation_updates=np.int64(2)))
    assert model.representation_updates == 2 and isinstance(model.representation_updates, int)


@pytest.mark.parametrize("algorithm", ["DiffRepSAC", "DiffRepCrossQ", "DiffRepTD3"])
def test_feature_updates_is_a_deprecated_name_of_representation_updates(algorithm):
    import sb3_diffrep

    cls = getattr(sb3_diffrep, algorithm)
    kwargs = {key: value for key, value in tiny_kwargs().items() if key != "representation_updates"}
    with pytest.warns(
        DeprecationWarning, match="feature_updates is deprecated: it is now called representation_updates"
    ) as record:
        model = cls("MlpPolicy", "Pendulum-v1", **kwargs, feature_updates=3)
    assert record[0].filename == __file__  # the user's line: Python's default filters show it
    assert model.representation_updates == 3 and not hasattr(model, "feature_updates")
    with pytest.raises(ValueError, match="feature_updates is the old name of representation_updates"):
        cls("MlpPolicy", "Pendulum-v1", **kwargs, feature_updates=3, representation_updates=2)


def test_check_supported_refuses_listed_arguments_unless_given_the_accepted_value():
    unsupported = {"tau": (None, "no target networks"), "ucb_coef": (0.0, "no UCB bonus")}
    check_supported("Algo", {"ucb_coef": 0.0, "gamma": 0.9}, unsupported)  # the accepted value; an unlisted argument
    with pytest.raises(ValueError, match=r"^Algo does not support ucb_coef=0\.1 \(only ucb_coef=0\.0 is accepted\): no UCB"):
        check_supported("Algo", {"ucb_coef": 0.1}, unsupported)
    with pytest.raises(ValueError, match=r"^Algo does not support tau=0\.005: no target networks$"):
        check_supported("Algo", {"gamma": 0.9, "tau": 0.005}, unsupported)


@pytest.mark.parametrize(
    "policy, algorithm",
    [(DiffRepSACPolicy, "DiffRepSAC"), (DiffRepCrossQPolicy, "DiffRepCrossQ"), (DiffRepTD3Policy, "DiffRepTD3")],
)
def test_policies_built_directly_refuse_discrete_actions_naming_their_algorithm(policy, algorithm):
    with pytest.raises(ValueError, match=rf"^{algorithm} supports Box \(continuous\) action spaces only, got Discrete\(3\)"):
        policy(spaces.Box(-1, 1, (2,)), spaces.Discrete(3), lambda _: 1e-3)


# --- issue #39: one rule for a setting that cannot act --------------------------------------------------------------

_IMAGES = dict(screen_height=36, screen_width=36, n_channels=1, discrete=False)


@pytest.mark.parametrize("algorithm", [DiffRepSAC, DiffRepTD3, DiffRepCrossQ])
@pytest.mark.parametrize(
    "setting, why",
    [
        (dict(psi_tau=0.01), r"psi_target_mode='online'|no Polyak copy"),
        (dict(encoder_tau=0.05), r"image"),
        (dict(ucb_regularization=2.0), r"ucb_coef=0|UCB bonus"),
        (dict(ucb_momentum=0.1), r"ucb_coef=0|UCB bonus"),
        (dict(ucb_update_interval=5), r"ucb_coef=0|UCB bonus"),
    ],
)
def test_a_setting_that_cannot_act_is_refused_naming_it_and_why(algorithm, setting, why):
    # DiffRepCrossQ refused these (no configuration of it uses them); DiffRepSAC and DiffRepTD3 accepted them silently
    # where the configuration leaves them nothing to act on (psi_tau without ψ̄, encoder_tau without an image input, the
    # UCB constants without the bonus). The one rule: a ValueError naming the algorithm, the setting and why.
    [(name, value)] = setting.items()
    with pytest.raises(ValueError, match=rf"^{algorithm.__name__} does not support {name}={value!r}.*: .*({why})"):
        algorithm("MlpPolicy", "Pendulum-v1", **tiny_kwargs(**setting))


@pytest.mark.parametrize("algorithm", [DiffRepSAC, DiffRepTD3])
@pytest.mark.parametrize(
    "policy, env, setting",
    [
        ("MlpPolicy", "Pendulum-v1", dict(psi_target_mode="ema_next", psi_tau=0.01)),  # they act
        ("MlpPolicy", "Pendulum-v1", dict(ucb_coef=0.1, ucb_regularization=2.0, ucb_momentum=0.1, ucb_update_interval=5)),
        ("CnnPolicy", FakeImageEnv(**_IMAGES), dict(encoder_tau=0.05, buffer_size=100)),
        ("MlpPolicy", "Pendulum-v1", dict(psi_tau=None, encoder_tau=0.01, ucb_regularization=1.0)),  # not set: defaults
        ("MlpPolicy", "Pendulum-v1", dict(variant="spectral2025", psi_target_mode="online")),  # the variant's psi_tau
    ],
)
def test_settings_that_act_or_that_the_user_did_not_set_are_accepted(algorithm, policy, env, setting, tmp_path):
    model = algorithm(policy, env, **tiny_kwargs(**setting))
    model.save(tmp_path / "model.zip")
    # psi_tau stored (= tau) in an online model, the default encoder_tau without images: a loaded model is not refused
    assert algorithm.load(tmp_path / "model.zip").psi_tau == model.psi_tau


@pytest.mark.parametrize("algorithm", [DiffRepSAC, DiffRepTD3])
def test_a_setting_that_cannot_act_is_refused_when_the_model_is_built_later(algorithm):
    # encoder_tau's refusal needs the built policy (an image input or not): the constructor's _init_setup_model=False
    # left it unchecked before; _setup_model checks it whenever it is called
    model = algorithm("MlpPolicy", "Pendulum-v1", **tiny_kwargs(encoder_tau=0.05), _init_setup_model=False)
    with pytest.raises(ValueError, match=rf"^{algorithm.__name__} does not support encoder_tau=0.05.*image"):
        model._setup_model()


@pytest.mark.parametrize("algorithm", [DiffRepSAC, DiffRepTD3, DiffRepCrossQ])
def test_a_load_override_that_cannot_act_is_refused_as_the_constructor_refuses_it(algorithm, tmp_path):
    algorithm("MlpPolicy", "Pendulum-v1", **tiny_kwargs()).save(tmp_path / "online.zip")  # psi_target_mode: online
    with pytest.raises(ValueError, match=rf"^{algorithm.__name__} does not support psi_tau=0.3"):
        algorithm.load(tmp_path / "online.zip", psi_tau=0.3)
    assert algorithm.load(tmp_path / "online.zip", learning_rate=1e-4).learning_rate == 1e-4  # other overrides: as SB3
    if algorithm is not DiffRepCrossQ:  # where ψ̄ exists the override acts, and is kept
        algorithm("MlpPolicy", "Pendulum-v1", **tiny_kwargs(psi_target_mode="ema_next")).save(tmp_path / "ema.zip")
        assert algorithm.load(tmp_path / "ema.zip", psi_tau=0.3).psi_tau == 0.3


@pytest.mark.parametrize(
    "saved, override",
    [
        (dict(), dict(psi_target_mode="ema_next")),  # ψ̄ was not built: the target would read the online ψ
        (dict(psi_target_mode="ema_next"), dict(psi_target_mode="online")),  # ψ̄ built and saved, then left unused
        (dict(), dict(variant="spectral2025")),  # the variant's settings are resolved at construction only
        (dict(reward_coef=0.0), dict(reward_coef=0.5)),  # no reward head to train
        (dict(), dict(ucb_coef=1.0)),  # no bonus in the saved state (SB3 failed with KeyError: 'policy.optimizer')
        (dict(ucb_coef=1.0), dict(ucb_coef=0.0)),  # a saved bonus without a module (AttributeError)
    ],
)
def test_a_load_override_that_needs_other_modules_is_refused_naming_it(saved, override, tmp_path):
    DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(**saved)).save(tmp_path / "model.zip")
    ((name, value),) = override.items()
    with pytest.raises(ValueError, match=rf"^DiffRepSAC.load: {name}={value!r} cannot be set on load: it decides"):
        DiffRepSAC.load(tmp_path / "model.zip", **override)
    with open(tmp_path / "model.zip", "rb") as file:  # a file object as well, left where it was
        with pytest.raises(ValueError, match=rf"^DiffRepSAC.load: {name}="):
            DiffRepSAC.load(file, **override)
        assert file.tell() == 0


def test_load_overrides_that_keep_the_modules_act_and_are_validated(tmp_path):
    DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(ucb_coef=1.0)).save(tmp_path / "model")
    loaded = DiffRepSAC.load(tmp_path / "model", ucb_coef=0.5, reward_coef=0.0, psi_target_mode="online")
    assert (loaded.ucb_coef, loaded.reward_coef, loaded.ucb_bonus is not None) == (0.5, 0.0, True)
    # the constructor's validation, which load skipped (representation_updates=-1 silently stopped ψ's updates)
    for override, message in [
        (dict(representation_updates=-1), "representation_updates must be an int >= 0, got -1"),
        (dict(representation_interval=0), "representation_interval must be an int >= 1"),
        (dict(exploration_epsilon=5.0), "exploration_epsilon must be a float in [0, 1], got 5.0"),
        (dict(check_finite="yes"), "check_finite must be a bool, got 'yes'"),
        (dict(ucb_coef="high"), "ucb_coef"),
    ]:
        with pytest.raises(ValueError, match=re.escape(message)):
            DiffRepSAC.load(tmp_path / "model", **override)
    DiffRepSAC("MlpPolicy", "Pendulum-v1", **tiny_kwargs(psi_target_mode="ema")).save(tmp_path / "ema")
    with pytest.raises(ValueError, match="critic_trains_psi=True cannot be combined with psi_target_mode='ema'"):
        DiffRepSAC.load(tmp_path / "ema", critic_trains_psi=True)


# --- issue #39: one place reads the Diff-SR arguments and makes the env ----------------------------------------------


@pytest.mark.parametrize("algorithm", [DiffRepSAC, DiffRepTD3, DiffRepCrossQ])
def test_one_place_reads_the_settings_and_makes_the_env(algorithm, monkeypatch):
    made = []
    make_env = sb3_diffrep.common.algorithm.maybe_make_env
    monkeypatch.setattr(
        "sb3_diffrep.common.algorithm.maybe_make_env", lambda env, verbose: made.append(env) or make_env(env, verbose)
    )
    with pytest.raises(
        TypeError, match=rf"^{algorithm.__name__}\.__init__\(\) got an unexpected keyword argument 'reward_cof'"
    ):
        algorithm("MlpPolicy", "Pendulum-v1", reward_cof=0.1)
    assert made == []  # refused before any env is made
    # a Diff-SR setting given as None is not set, for every algorithm (DiffRepCrossQ refused psi_tau=None)
    model = algorithm("MlpPolicy", "Pendulum-v1", psi_tau=None, reward_coef=None, _init_setup_model=False)
    assert made == ["Pendulum-v1"] and model.reward_coef == 0.1

    # A subclass's refusals read the settings given through policy_kwargs too (DiffRepCrossQ had its own check for
    # psi_target_mode there); its errors name it, that of a Discrete action space included (DiffRepCrossQ's named
    # DiffRepCrossQ).
    class Strict(algorithm):
        unsupported_settings = {**algorithm.unsupported_settings, "critic_trains_psi": (False, "ψ by score matching only")}

    with pytest.raises(ValueError, match=r"^Strict does not support critic_trains_psi=True \(only critic_trains_psi=False"):
        Strict("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(critic_trains_psi=True))
    with pytest.raises(ValueError, match=r"^Strict supports Box \(continuous\) action spaces only, got Discrete\(2\)"):
        Strict("MlpPolicy", "CartPole-v1")


def test_the_policy_mixin_checks_the_spaces_naming_the_policys_algorithm():
    # One check of the action space for every policy, in RepresentationPolicyMixin, naming algorithm_name.
    class OtherAlgorithmPolicy(DiffRepSACPolicy):
        algorithm_name = "OtherAlgorithm"

    with pytest.raises(ValueError, match=r"^OtherAlgorithm supports Box \(continuous\) action spaces only"):
        OtherAlgorithmPolicy(spaces.Box(-1, 1, (2,)), spaces.Discrete(3), lambda _: 1e-3)

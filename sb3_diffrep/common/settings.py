"""
The Diff-SR settings of every Diff-SR algorithm (``DiffRepSAC``; ``DiffRepCrossQ`` fixes some of them), resolved
(explicit argument > ``policy_kwargs`` entry > variant > library default) and validated in one place.

Settings that a building block receives and checks itself when the model is built are not checked again here:
the noise schedule and its level count, ``noise_scale`` and the UCB constants (:mod:`sb3_diffrep.common`), and the
settings the policy shares (``psi_target_mode``, ``critic_trains_psi``: ``DiffRepSACPolicy``). Each value has
exactly one check, with a message that names it.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, TypedDict

import numpy as np
from stable_baselines3.common.type_aliases import Schedule

from sb3_diffrep.common.losses import SCORE_TARGETS
from sb3_diffrep.common.validation import check_choice, check_coefficient, check_fraction, check_positive
from sb3_diffrep.common.variants import LIBRARY_DEFAULTS, VARIANTS

PSI_TARGET_MODES = ("online", "ema_next", "ema")
TEMPERATURE_LOSSES = ("log_alpha", "alpha")

#: ``DiffRepSAC`` arguments that the policy needs too: they are passed on through ``policy_kwargs``.
POLICY_SETTINGS = ("psi_target_mode", "critic_trains_psi", "representation_lr")


def _check_count(name: str, value: Any, minimum: int, meaning: str = "") -> int:
    """:return: ``value`` as an int if it is an int ``>= minimum``; raise a ``ValueError`` naming ``name`` otherwise"""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        hint = f" ({meaning})" if meaning else ""
        raise ValueError(f"{name} must be an int >= {minimum}{hint}, got {value!r}")
    return int(value)


class DiffRepKwargs(TypedDict, total=False):
    """
    The Diff-SR settings as keyword arguments (``None``: not set), for an algorithm that takes them as
    ``**diffrep_kwargs`` (``DiffRepSAC``, ``DiffRepTD3``, ``DiffRepCrossQ``; read by
    ``DiffRepAlgorithm._resolve_settings``); see :class:`DiffRepSettings` and ``DiffRepSAC`` for their meaning.
    """

    representation_updates: int | None
    #: Deprecated name of ``representation_updates`` (0.2); read as it, with a ``DeprecationWarning``
    feature_updates: int | None
    representation_interval: int | None
    representation_lr: float | Schedule | None
    representation_pretrain_steps: int | None
    noise_schedule: str | None
    n_noise_levels: int | None
    noise_scale: float | None
    score_target: str | None
    reward_coef: float | None
    ortho_coef: float | None
    psi_target_mode: str | None
    psi_tau: float | None
    critic_trains_psi: bool | None
    exploration_epsilon: float | None
    ucb_coef: float | None
    critic_loss_coef: float | None
    temperature_loss: str | None


@dataclasses.dataclass(frozen=True)
class DiffRepSettings:
    """
    The resolved Diff-SR settings of a ``DiffRepSAC`` model (see ``DiffRepSAC`` for their meaning). Built by
    :meth:`resolve`; the values are validated and normalised (ints, floats, bools) on construction.
    """

    representation_updates: int
    representation_interval: int
    representation_lr: float | Schedule
    representation_pretrain_steps: int
    noise_schedule: str
    n_noise_levels: int
    noise_scale: float
    score_target: str
    reward_coef: float
    ortho_coef: float
    psi_target_mode: str
    psi_tau: float | None
    critic_trains_psi: bool
    exploration_epsilon: float
    ucb_coef: float
    critic_loss_coef: float
    temperature_loss: str

    def __post_init__(self) -> None:
        if not callable(self.representation_lr):
            check_positive("representation_lr", self.representation_lr, "a finite float > 0 or a schedule")
        checked: dict[str, Any] = dict(
            representation_updates=_check_count("representation_updates", self.representation_updates, 0),
            representation_pretrain_steps=_check_count(
                "representation_pretrain_steps", self.representation_pretrain_steps, 0, "0: no pre-training"
            ),
            representation_interval=_check_count(
                "representation_interval", self.representation_interval, 1, "1: every gradient step"
            ),
            score_target=check_choice("score_target", self.score_target, SCORE_TARGETS),
            reward_coef=check_coefficient("reward_coef", self.reward_coef),
            ortho_coef=check_coefficient("ortho_coef", self.ortho_coef),
            ucb_coef=check_coefficient("ucb_coef", self.ucb_coef),
            critic_loss_coef=check_positive("critic_loss_coef", self.critic_loss_coef),
            psi_tau=None if self.psi_tau is None else check_fraction("psi_tau", self.psi_tau),
            exploration_epsilon=check_fraction("exploration_epsilon", self.exploration_epsilon),
            temperature_loss=check_choice("temperature_loss", self.temperature_loss, TEMPERATURE_LOSSES),
        )
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    @classmethod
    def resolve(
        cls,
        variant: str | None,
        explicit: dict[str, Any],
        policy_kwargs: dict[str, Any] | None,
        algorithm: str = "DiffRepSAC",
        defaults: dict[str, Any] | None = None,
        stacklevel: int = 3,
    ) -> tuple[DiffRepSettings, dict[str, Any]]:
        """
        Merge, for every setting, the first of: the explicit argument (not ``None``), the ``policy_kwargs`` entry
        (for the settings the policy shares, :data:`POLICY_SETTINGS`), the algorithm's own default (a convention of its
        base algorithm, e.g. TD3's critic loss scale 1, which no variant changes), the variant's value, the library
        default. ``policy_kwargs`` are merged over the variant's network settings in the same way (see
        :func:`resolve_policy_kwargs`), and receive the shared settings.

        :param variant: ``None`` (library defaults) or a key of :data:`~sb3_diffrep.common.variants.VARIANTS`
        :param explicit: Diff-SR arguments as passed to the algorithm (``None``: not set)
        :param policy_kwargs: ``policy_kwargs`` as passed
        :param algorithm: The algorithm's name, for error messages
        :param defaults: The algorithm's own defaults, over the variant's and the library's values
        :param stacklevel: Frames from here to the user's call, for the warning of a deprecated name (3: the user
            called the algorithm's constructor, which called this)
        :return: ``(settings, policy_kwargs)``, fully resolved
        :raises TypeError: For an argument that is not a Diff-SR setting
        """
        explicit = upgrade_setting_names(explicit, stacklevel=stacklevel + 1)
        unknown = [name for name in explicit if name not in LIBRARY_DEFAULTS]
        if unknown:
            raise TypeError(f"{algorithm}.__init__() got an unexpected keyword argument {unknown[0]!r}")
        if variant is not None and variant not in VARIANTS:
            raise ValueError(f"Unknown variant {variant!r}: expected None or one of {list(VARIANTS)}")
        preset = VARIANTS[variant] if variant is not None else {"algorithm": {}, "policy": {}}
        user_policy_kwargs = dict(policy_kwargs or {})
        values = {**LIBRARY_DEFAULTS, **preset["algorithm"], **(defaults or {})}
        for name in POLICY_SETTINGS:
            if name in user_policy_kwargs:
                given = explicit.get(name)
                if given is not None and given != user_policy_kwargs[name]:
                    raise ValueError(
                        f"policy_kwargs[{name!r}]={user_policy_kwargs[name]!r} conflicts with {name}={given!r}: "
                        f"set it once, as a {algorithm} argument"
                    )
                values[name] = user_policy_kwargs[name]
        values.update({key: value for key, value in explicit.items() if value is not None})
        settings = cls(**values)
        if "reward_head" in user_policy_kwargs and bool(user_policy_kwargs["reward_head"]) != (settings.reward_coef > 0):
            raise ValueError("policy_kwargs['reward_head'] is set from reward_coef (> 0 builds the head); do not pass it")
        resolved = resolve_policy_kwargs(preset["policy"], user_policy_kwargs)
        resolved.update({name: getattr(settings, name) for name in POLICY_SETTINGS})
        resolved["reward_head"] = settings.reward_coef > 0
        return settings, resolved


#: Deprecated Diff-SR argument names and their names now (``representation_updates`` was ``feature_updates`` in 0.2).
RENAMED_SETTINGS = {"feature_updates": "representation_updates"}


def upgrade_setting_names(settings: dict[str, Any], warn: bool = True, stacklevel: int = 2) -> dict[str, Any]:
    """
    The one place old Diff-SR argument names map to their names now (:data:`RENAMED_SETTINGS`): constructor arguments
    and the attributes of a model saved by 0.2.

    :param settings: Arguments (or a saved model's attributes) by name
    :param warn: Issue a ``DeprecationWarning`` for each old name (a user's argument; not for a saved model)
    :param stacklevel: The warning's ``stacklevel`` (the user's call, for the default filters to show it)
    :return: The same, old names replaced
    :raises ValueError: If an old name and its new name are both set (not ``None``)
    """
    upgraded = dict(settings)
    for old, new in RENAMED_SETTINGS.items():
        if old not in upgraded:
            continue
        value = upgraded.pop(old)
        if upgraded.get(new) is not None and value is not None:
            raise ValueError(f"{old} is the old name of {new}: pass {new} only")
        if warn:
            warnings.warn(f"{old} is deprecated: it is now called {new}", DeprecationWarning, stacklevel=stacklevel)
        if upgraded.get(new) is None:
            upgraded[new] = value
    return upgraded


def resolve_policy_kwargs(preset: dict[str, Any], user: dict[str, Any]) -> dict[str, Any]:
    """
    ``policy_kwargs`` of the user over a variant's network settings. A user's ``net_arch`` sets the critic heads'
    hidden widths as in SAC (a list: actor and critic; a dict: its ``qf`` entry), so it also replaces the
    variant's ``critic_net_arch``, unless the user passes ``critic_net_arch`` too. ``feature_dim`` (deprecated) is
    read as ``psi_dim``.

    :param preset: The variant's policy settings
    :param user: ``policy_kwargs`` as passed
    :return: The merged ``policy_kwargs``
    """
    if "feature_dim" in user:
        user = upgrade_policy_kwargs(user)
    merged = {**preset, **user}
    net_arch = user.get("net_arch")
    user_sets_critic = isinstance(net_arch, list | tuple) or (isinstance(net_arch, dict) and "qf" in net_arch)
    if user_sets_critic and "critic_net_arch" not in user:
        merged.pop("critic_net_arch", None)
    return merged


def upgrade_policy_kwargs(policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """
    ``policy_kwargs`` with the names of 0.1 mapped to today's (``feature_dim`` → ``psi_dim``, with a
    ``DeprecationWarning``): for arguments given by a user, and for models saved by 0.1 (at load time).

    :param policy_kwargs: Policy keyword arguments
    :return: A new dict
    :raises ValueError: If both ``feature_dim`` and ``psi_dim`` (not ``None``) are given
    """
    if "feature_dim" not in policy_kwargs:
        return dict(policy_kwargs)
    upgraded = dict(policy_kwargs)
    feature_dim = upgraded.pop("feature_dim")
    if upgraded.get("psi_dim") is not None and feature_dim is not None:
        raise ValueError("policy_kwargs: give psi_dim only (feature_dim is its deprecated name), not both")
    warnings.warn("policy_kwargs['feature_dim'] is deprecated: use 'psi_dim'", DeprecationWarning, stacklevel=3)
    if feature_dim is not None:
        upgraded["psi_dim"] = feature_dim
    return upgraded

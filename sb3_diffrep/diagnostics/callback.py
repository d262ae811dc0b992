"""
:class:`RepresentationDiagnosticsCallback`: the model-quality diagnostics (and, optionally, the Q probe) logged to
SB3's logger during training, so that they show in tensorboard under ``diagnostics/``.

It leaves training unchanged: it never steps the training env (held-out transitions come from a separate eval env),
the samplers use their own seeded generators, and the python, numpy and torch (CPU and CUDA) random states and the
policy's training mode are saved before and restored after each evaluation.
"""

from __future__ import annotations

import random
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_diffrep.diagnostics.model_quality import check_model_and_env, model_quality

__all__ = ["RepresentationDiagnosticsCallback"]


class RepresentationDiagnosticsCallback(BaseCallback):
    """
    Every ``eval_freq`` calls (env steps of one env), measure the one-step model on ``n_transitions`` held-out
    transitions (:func:`~sb3_diffrep.diagnostics.model_quality.model_quality`) and record
    ``diagnostics/next_state_r2`` (mean over dimensions), ``diagnostics/next_state_r2_linear``,
    ``diagnostics/next_state_r2_identity``, ``diagnostics/coverage_50`` and ``diagnostics/coverage_90`` (and their
    baselines'), ``diagnostics/rollout_nrmse_final`` when ``rollout_steps > 0``, and, with ``q_probe=True``,
    ``diagnostics/q_probe_r2`` (held-out R² of Q^{π_ε} on the trained φ, mean over ε) with its ``_untrained`` and
    ``_rff`` baselines.

    :param eval_freq: Evaluate every this many calls (> 0)
    :param eval_env: The held-out env (an env or an env id); ``None``: a new instance of the model's env id. Never the
        training env
    :param n_transitions: Held-out one-step transitions
    :param n_samples: Samples per ``(s, a)``
    :param rollout_steps: Open-loop steps (0: none, the default, to keep it cheap)
    :param n_rollouts: Held-out segments rolled out
    :param sampler: ``"langevin"`` or ``"ancestral"``
    :param steps: Noise levels the sampler visits
    :param q_probe: Also run the Q-expressiveness probe (off by default: it rolls out the env many times)
    :param q_probe_kwargs: Settings of :func:`~sb3_diffrep.diagnostics.probe.q_expressiveness_probe` (cheap
        defaults: ``n_states=20, n_rollouts=1, horizon=50``)
    :param seed: Seed of the held-out episodes and the sampler (the same at each evaluation)
    :param verbose: 1: print the scalars at each evaluation
    """

    def __init__(
        self,
        eval_freq: int = 5000,
        eval_env: gym.Env | str | None = None,
        n_transitions: int = 100,
        n_samples: int = 16,
        rollout_steps: int = 0,
        n_rollouts: int = 4,
        sampler: str = "langevin",
        steps: int | None = 50,
        q_probe: bool = False,
        q_probe_kwargs: dict[str, Any] | None = None,
        seed: int = 0,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        for name, value, low in (
            ("eval_freq", eval_freq, 1), ("n_transitions", n_transitions, 2), ("n_samples", n_samples, 1),
            ("n_rollouts", n_rollouts, 1), ("rollout_steps", rollout_steps, 0),
        ):  # fmt: skip
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
        self.eval_freq = eval_freq
        self.eval_env = eval_env
        self.quality_kwargs: dict[str, Any] = dict(
            n_transitions=n_transitions, n_samples=n_samples, rollout_steps=rollout_steps, n_rollouts=n_rollouts,
            sampler=sampler, steps=steps, seed=seed, progress_bar=False,
        )  # fmt: skip
        self.q_probe = q_probe
        self.q_probe_kwargs = {"n_states": 20, "n_rollouts": 1, "horizon": 50, "seed": seed, **(q_probe_kwargs or {})}
        self.q_probe_kwargs["progress_bar"] = False
        self.last_scalars: dict[str, float] = {}
        self._env: gym.Env | None = None

    def _init_callback(self) -> None:
        check_model_and_env(self.model)
        if isinstance(self.eval_env, gym.Env):
            self._env = self.eval_env
        else:
            env_id = self.eval_env
            if env_id is None:
                spec = self.training_env.get_attr("spec")[0]
                if spec is None:
                    raise ValueError("The training env has no registered id: pass eval_env (an env or an env id)")
                env_id = spec.id
            self._env = gym.make(str(env_id))
        check_model_and_env(self.model, self._env)

    def _on_step(self) -> bool:
        buffer = getattr(self.model, "replay_buffer", None)  # off-policy models only
        if self.n_calls % self.eval_freq == 0 and buffer is not None and buffer.size() > 1:
            self.evaluate()
        return True

    def evaluate(self) -> dict[str, float]:
        """
        Run the diagnostics now and record them, with every random state and the training mode restored afterwards.

        :return: The recorded scalars (without the ``diagnostics/`` prefix)
        """
        states = (random.getstate(), np.random.get_state(), th.get_rng_state())
        cuda_states = th.cuda.get_rng_state_all() if th.cuda.is_available() else None
        training = self.model.policy.training
        try:
            scalars = model_quality(self.model, self._env, **self.quality_kwargs).scalars()
            if self.q_probe:
                scalars.update(self._q_probe_scalars())
        finally:
            random.setstate(states[0])
            np.random.set_state(states[1])
            th.set_rng_state(states[2])
            if cuda_states is not None:
                th.cuda.set_rng_state_all(cuda_states)
            self.model.policy.set_training_mode(training)
        for key, value in scalars.items():
            self.logger.record(f"diagnostics/{key}", value)
        if self.verbose >= 1:
            print(f"Diagnostics at {self.num_timesteps} steps: " + ", ".join(f"{k}={v:.3f}" for k, v in scalars.items()))
        self.last_scalars = scalars
        return scalars

    def _q_probe_scalars(self) -> dict[str, float]:
        from sb3_diffrep.diagnostics.probe import q_expressiveness_probe

        spec = self._env.spec if self._env is not None else None
        env = spec.id if spec is not None else None
        result = q_expressiveness_probe(self.model, env=env, **self.q_probe_kwargs)
        return {
            f"q_probe_r2{'' if name == 'trained' else '_' + name}": float(np.mean([fit.r2 for fit in fits.values()]))
            for name, fits in result.q.items()
        }

    def _on_training_end(self) -> None:
        if self._env is not None and not isinstance(self.eval_env, gym.Env):
            self._env.close()

"""The benchmark's SAC control with the run-wide target interval (the algorithms by name: :mod:`sb3_diffrep.registry`)."""

from __future__ import annotations

from stable_baselines3 import SAC


class RunIntervalSAC(SAC):
    """
    SB3's SAC with ``target_update_interval`` counted over the whole run, as DiffRepSAC counts it: the control that
    gives SAC the 2024 reference code's SAC loop (the ``sac_loop2024`` label, the control of ``diffrep_sac_loop2024``).

    SB3's ``SAC.train`` updates the targets when ``gradient_step % target_update_interval == 0``, with
    ``gradient_step`` restarting at 0 in every ``train()`` call; at ``train_freq=1, gradient_steps=1`` each call has
    the single step 0, so the targets move at every step whatever the interval. Here every gradient step is one
    ``SAC.train(1)`` call (SAC's own update, not a copy), and for the steps whose run-wide index (``_n_updates``, the
    count DiffRepSAC uses) is not a multiple of the interval the Polyak coefficient ``tau`` is 0 during that call:
    ``polyak_update`` then computes ``target * 1 + online * 0``, which leaves the targets exactly unchanged.
    ``tau`` is restored after each call, so it is saved and logged unchanged. Differences from SB3's SAC besides the
    target schedule: with several gradient steps per rollout the ``train/*`` logs are those of the last step, and
    running statistics of batch-norm layers in the critic (SAC's MLP policies have none) would be copied at every
    step.
    """

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        tau = self.tau
        try:
            for _ in range(gradient_steps):
                self.tau = tau if self._n_updates % self.target_update_interval == 0 else 0.0
                super().train(1, batch_size)
        finally:
            self.tau = tau

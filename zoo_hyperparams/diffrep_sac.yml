# rl-baselines3-zoo hyperparameters for DiffRepSAC (sb3_diffrep), used by
#   python -m sb3_diffrep.zoo train --algo diffrep_sac --env <ENV_ID>
# when no -conf/--conf-file is given. Keys other than the zoo's own (n_timesteps, policy, normalize, env_kwargs,
# ...) go to the DiffRepSAC constructor; Diff-SR settings not listed use the library defaults (README, "Defaults").

# Environments not listed: SB3 SAC's defaults with DiffRepSAC's library defaults.
default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'

# Pendulum-v1: the zoo's sac.yml entry (20k steps, learning rate 1e-3).
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3

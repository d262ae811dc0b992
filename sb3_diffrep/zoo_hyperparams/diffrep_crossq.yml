# rl-baselines3-zoo hyperparameters for DiffRepCrossQ (sb3_diffrep), used by
#   python -m sb3_diffrep.zoo train --algo diffrep_crossq --env <ENV_ID>
# when no -conf/--conf-file is given. Keys other than the zoo's own (n_timesteps, policy, normalize, env_kwargs,
# ...) go to the DiffRepCrossQ constructor; settings not listed take its defaults: CrossQ's (learning rate 1e-3,
# Adam betas (0.5, 0.999), policy_delay 3, critic 1024x2, actor 256x2, BatchRenorm momentum 0.01) and DiffRepSAC's
# library-default representation (energy score head, psi 256-d, one representation update at lr 3e-4, reward head
# 0.1; docs/guide/method.md "Library defaults").
# policy_kwargs net_arch sets the actor and the Q heads' widths after their RFF layer, as in CrossQ.
#
# Sources of the non-default values:
#   [zoo]   rl_zoo3 2.9.2 hyperparams/crossq.yml, the CrossQ entry for the same task (its -v4 entry for MuJoCo)
#   [paper] the Diff-SR paper's protocol: 200K environment steps on the MBBL tasks (Table 1), as diffrep_sac.yml

# Environments not listed: CrossQ's defaults with DiffRepSAC's library-default representation.
default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'

# [zoo] 20k steps, actor and critic 256x2, policy_delay 2
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  policy_delay: 2
  policy_kwargs: "dict(net_arch=[256, 256])"

# MuJoCo: [paper] 200K steps; [zoo] everything else (5000 warm-up steps, learning rate 1e-3, policy_delay 3,
# critic 2048x2). buffer_size 2e5 = the whole run (identical to the zoo's 1e6 for a 200K-step run, 5x less memory).
HalfCheetah-v5: &mujoco-defaults
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  buffer_size: 200000
  learning_rate: !!float 1e-3
  learning_starts: 5000
  policy_delay: 3
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], qf=[2048, 2048]))"

Hopper-v5:
  <<: *mujoco-defaults

Walker2d-v5:
  <<: *mujoco-defaults

# MBBL gym_fant (Ant-ET, 27-dim observation) = Ant-v5 without the contact forces, as in diffrep_sac.yml
Ant-v5:
  <<: *mujoco-defaults
  env_kwargs:
    include_cfrc_ext_in_observation: False

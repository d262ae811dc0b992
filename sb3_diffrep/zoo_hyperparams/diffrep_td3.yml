# rl-baselines3-zoo hyperparameters for DiffRepTD3 (sb3_diffrep), used by
#   python -m sb3_diffrep.zoo train --algo diffrep_td3 --env <ENV_ID>
# when no -conf/--conf-file is given. Keys other than the zoo's own (n_timesteps, policy, noise_type, env_kwargs,
# ...) go to the DiffRepTD3 constructor; settings not listed take its defaults: SB3's TD3 (learning rate 1e-3,
# policy_delay 2, target policy noise 0.2 clipped at 0.5) and DiffRepSAC's library-default representation (energy
# score head, psi 256-d, one representation update at lr 3e-4, reward head 0.1; docs/guide/method.md "Library defaults").
# policy_kwargs net_arch sets the actor and the Q heads' widths after their RFF layer, as in TD3; qf=[256] keeps
# DiffRepSAC's Q heads (one hidden layer of 256 after the RFF layer).
#
# Sources of the non-default values:
#   [zoo]   rl_zoo3 2.9.2 hyperparams/td3.yml, the TD3 entry for the same task (its -v4 entry for MuJoCo)
#   [paper] the Diff-SR paper's protocol: 200K environment steps on the MBBL tasks (Table 1), as diffrep_sac.yml
#   [sac]   diffrep_sac.yml's value for the task (critic_trains_psi, chosen there by the standard benchmark)

# Environments not listed: TD3's defaults with DiffRepSAC's library-default representation.
default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'

# [zoo] everything (20k steps, Gaussian exploration noise 0.1, actor 400x300), Q heads as DiffRepSAC's
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  gamma: 0.98
  buffer_size: 200000
  learning_starts: 10000
  noise_type: 'normal'
  noise_std: 0.1
  learning_rate: !!float 1e-3
  policy_kwargs: "dict(net_arch=dict(pi=[400, 300], qf=[256]))"

# MuJoCo: [paper] 200K steps; [zoo] 10000 warm-up steps, Gaussian exploration noise 0.1, learning rate 1e-3,
# batch 256, actor 400x300. buffer_size 2e5 = the whole run (identical to the zoo's 1e6 for a 200K-step run).
HalfCheetah-v5: &mujoco
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  buffer_size: 200000
  learning_starts: 10000
  noise_type: 'normal'
  noise_std: 0.1
  learning_rate: !!float 1e-3
  batch_size: 256
  policy_kwargs: "dict(net_arch=dict(pi=[400, 300], qf=[256]))"
  critic_trains_psi: True  # [sac]

Hopper-v5:
  <<: *mujoco

Walker2d-v5:
  <<: *mujoco

Ant-v5:
  <<: *mujoco
  env_kwargs:
    include_cfrc_ext_in_observation: False

Humanoid-v5:
  <<: *mujoco
  critic_trains_psi: False  # [sac]

Swimmer-v5:
  <<: *mujoco
  gamma: 0.999
  critic_trains_psi: False  # [sac]

Reacher-v5:
  <<: *mujoco

InvertedPendulum-v5:
  <<: *mujoco
  critic_trains_psi: False  # [sac]

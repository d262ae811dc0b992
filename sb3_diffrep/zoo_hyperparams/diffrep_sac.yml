# rl-baselines3-zoo hyperparameters for DiffRepSAC (sb3_diffrep), used by
#   python -m sb3_diffrep.zoo train --algo diffrep_sac --env <ENV_ID>
# when no -conf/--conf-file is given. Keys other than the zoo's own (n_timesteps, policy, normalize, env_kwargs,
# ...) go to the DiffRepSAC constructor; settings not listed take the library defaults (docs/guide/method.md, "Reference configurations and defaults").
# policy_kwargs net_arch sets actor and critic heads as in SAC; the entries below that give only the actor's widths
# pin critic_net_arch=[256] (the library default), with which their results were measured.
#
# Sources of the non-default values:
#   [zoo]   rl_zoo3 2.9.2 hyperparams/sac.yml, the SAC entry for the same task (its -v4 entry for MuJoCo)
#   [rlrep] the NeurIPS 2024 Diff-SR-SAC MuJoCo code (haotiansun14/rl-rep, agent/diffsrsac, main.py). Its SAC
#           loop (25k random warm-up steps, initial temperature 0.1, target update every 2 steps, batch 256;
#           sb3_diffrep.diffrep_sac.REFERENCE_SAC_KWARGS["neurips2024"]) was the MuJoCo entries' in 0.1.x; add
#             -params learning_starts:25000 ent_coef:"'auto_0.1'" target_update_interval:2
#           to train with it. Its representation settings (bilinear head, 4 representation updates at lr 3e-3, 1%
#           epsilon-greedy, ELU actor) are `variant: neurips2024`; add  -params variant:"'neurips2024'"  to train
#           with them (about 6x slower per env step on a CPU, docs/perf-notes.md), and  critic_trains_psi:False  on
#           the entries marked [bench] (an entry's value beats the variant's; with variant spectral2025, whose
#           psi_target_mode 'ema' cannot be combined with it, the model refuses to build). Without it: the library
#           defaults (energy score head, one representation update at lr 3e-4, reward head 0.1; docs/guide/method.md "Library
#           defaults").
#   [paper] the paper's protocol: 200K environment steps on the MBBL tasks (Table 1)
#   [cpu]   a deviation for cost on CPUs, with the measurement in the comment
#   [bench] measured on this project's benchmark (docs/results/standard.md, 3 seeds each): critic_trains_psi: True, the
#           critic's TD gradient into psi besides score matching. A deviation from both state-based reference codes
#           (they keep psi out of the critic's gradient; the authors' image code lets it in). Standard profile
#           (50K steps) against the same entry without it: Hopper-v5 586 +- 136 vs 371 +- 28, HalfCheetah-v5
#           4670 vs 4496, Walker2d-v5 488 vs 389, Ant-v5 628 vs 493; quick profile (10K) Reacher-v5 -7.5 vs -7.7.
#           Not set where it lost (InvertedPendulum-v5, 874 +- 178 vs 1000 +- 0 at 10K) or was not measured.
#           Train without it:  -params critic_trains_psi:False

# Environments not listed: SAC's defaults with DiffRepSAC's library defaults.
default:
  n_timesteps: !!float 1e6
  policy: 'MlpPolicy'

# [zoo] 20k steps, learning rate 1e-3
Pendulum-v1:
  n_timesteps: 20000
  policy: 'MlpPolicy'
  learning_rate: !!float 1e-3

# [zoo] every value is the zoo's tuned SAC entry
MountainCarContinuous-v0:
  n_timesteps: !!float 50000
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  buffer_size: 50000
  batch_size: 512
  ent_coef: 0.1
  train_freq: 32
  gradient_steps: 32
  gamma: 0.9999
  tau: 0.01
  learning_starts: 0
  use_sde: True
  policy_kwargs: "dict(log_std_init=-3.67, net_arch=[64, 64], critic_net_arch=[256], use_expln=True)"

# MuJoCo: [paper] 200K steps; [zoo] SAC loop (the zoo's SAC -v4 MuJoCo entries: 10k warm-up steps, initial
# temperature 1, target update every step, batch 256); library-default representation, except [bench]'s
# critic_trains_psi on the five entries that set it.
# The SAC loop is the zoo's, not [rlrep]'s, since 0.2.0: on the standard profile (50K steps, 3 seeds,
# docs/results/standard.md) it gave DiffRepSAC a higher return and area under the curve on HalfCheetah, Hopper, Walker2d
# and Ant (v5) than the reference code's loop.
# buffer_size 2e5 = the whole run (identical to the reference's 1e6 for a 200K-step run, 5x less memory).
# The anchor *mujoco is these settings without [bench]'s critic_trains_psi.
HalfCheetah-v5:
  <<: &mujoco
    n_timesteps: !!float 2e5
    policy: 'MlpPolicy'
    learning_starts: 10000
    ent_coef: 'auto'
    target_update_interval: 1
    batch_size: 256
    buffer_size: 200000
  critic_trains_psi: True  # [bench]

# MBBL gym_fhopper (Hopper-ET) = Hopper-v5 defaults
Hopper-v5:
  <<: *mujoco
  critic_trains_psi: True  # [bench]

# MBBL gym_fwalker2d (Walker-ET) = Walker2d-v5 defaults
Walker2d-v5:
  <<: *mujoco
  critic_trains_psi: True  # [bench]

# MBBL gym_fant (Ant-ET, 27-dim observation) = Ant-v5 without the contact forces (v5's default obs is 105-dim)
Ant-v5:
  <<: *mujoco
  critic_trains_psi: True  # [bench]
  env_kwargs:
    include_cfrc_ext_in_observation: False

# MBBL gym_humanoid (Humanoid-ET) = Humanoid-v5 defaults (348-dim observation).
# [cpu] with variant neurips2024 also pass  -params "policy_kwargs:dict(score_model='energy')": the bilinear
# head's zeta has d x 348 outputs (~46M parameters), ~706 ms per representation update on a 2-core CPU.
Humanoid-v5:
  <<: *mujoco

# MBBL gym_slimhumanoid (S-Humanoid-ET, 45-dim observation): registered by sb3_diffrep.envs
SlimHumanoid-v5:
  <<: *mujoco

# [zoo] gamma 0.999 (Swimmer-v4 entry); not an MBBL task
Swimmer-v5:
  <<: *mujoco
  gamma: 0.999

# MBBL gym_reacher = Reacher-v5 (50-step episodes); no zoo SAC entry
Reacher-v5:
  <<: *mujoco
  critic_trains_psi: True  # [bench]

# MBBL gym_invertedPendulum differs (reward -theta^2, 100 steps, no termination); v5 gives +1 per step
InvertedPendulum-v5:
  <<: *mujoco

# not an MBBL task; no zoo SAC entry
InvertedDoublePendulum-v5:
  <<: *mujoco

# not an MBBL task; no zoo SAC entry
Pusher-v5:
  <<: *mujoco

# State-based POMDPs (sb3_diffrep.envs): positions only, velocities hidden (MaskVelocityWrapper), with a history of
# the last 3 observations (the authors' image code stacks 3 frames). DiffRepSAC sees the stacked observation and
# diffuses the newest frame of the next one (stacked_frames is set from VecFrameStack). Otherwise the MuJoCo entry.
# The same wrappers on any task:  env_wrapper: sb3_diffrep.common.wrappers.MaskVelocityWrapper  +  frame_stack: 3
# critic_trains_psi stays False here (DiffRepSAC's default: *mujoco leaves it unset), though the authors' POMDP code trains psi
# with the critic's gradient (True). The project's rule changes it only if True beats False at 200K on both masked tasks
# (>= 3 seeds each). On HalfCheetah-MaskedVel-v5 True does not (docs/results/paper_budget.md): final return at 200K
# 1829.6 +- 308.0 with True (3 seeds) against 2755.4 +- 798.8 with False (3 seeds: 3204, 1633, 3429); at 50K
# 888.6 +- 313.4 against 1556.8 +- 550.8 (3 seeds each, the POMDP campaign). So False stays whatever
# Walker2d-MaskedVel-v5 shows (True: 657.6 +- 55.4 at 200K).
HalfCheetah-MaskedVel-v5:
  <<: *mujoco
  frame_stack: 3

Hopper-MaskedVel-v5:
  <<: *mujoco
  frame_stack: 3

Walker2d-MaskedVel-v5:
  <<: *mujoco
  frame_stack: 3

# positions only (13 dims: the contact forces of Ant-v5's observation are not positions either)
Ant-MaskedVel-v5:
  <<: *mujoco
  frame_stack: 3

# Goal-conditioned gymnasium-robotics tasks with HER. [zoo] the zoo's SAC/TQC FetchReach-v1 entry: VecNormalize on
# observations, gamma 0.95, learning rate 1e-3, 1000 warm-up steps, batch 256, actor [64, 64], one critic head,
# HER 'future' with 4 sampled goals. psi reads observation and both goals; the score model diffuses the next
# 'observation' only (the transition does not depend on the goal, so relabelled goals keep the target valid).
FetchReach-v4:
  n_timesteps: 20000
  policy: 'MultiInputPolicy'
  buffer_size: 1000000
  ent_coef: 'auto'
  batch_size: 256
  gamma: 0.95
  learning_rate: !!float 1e-3
  learning_starts: 1000
  normalize: True
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[64, 64], critic_net_arch=[256], n_critics=1)"

# [zoo] the zoo's TQC FetchPush-v1 entry (1M steps, batch 2048, tau 0.05, actor [512, 512, 512]); two critic
# heads on psi. On a 2-core CPU this is days of training: see docs/results/standard.md for what was measured.
FetchPush-v4:
  n_timesteps: !!float 1e6
  policy: 'MultiInputPolicy'
  buffer_size: 1000000
  batch_size: 2048
  gamma: 0.95
  learning_rate: !!float 1e-3
  tau: 0.05
  normalize: True
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[512, 512, 512], critic_net_arch=[256], n_critics=2)"

# The benchmark's named campaigns (python -m sb3_diffrep.benchmark --profile NAME; a campaign of your own in the same
# form: --profile-file my_campaigns.yml --profile NAME). Read by sb3_diffrep.benchmark.profiles.load_profiles.
#
# A profile: envs (Gymnasium id: env steps per run), seeds (0 .. K-1), eval_freq, eval_episodes, window (env steps of
# the paper's last-window statistic), and either labels (run label: what it trains) or algos (one label per algorithm,
# with the algo_overrides over its entry). budgets: run label: env steps on every env of the profile, or
# {env id: env steps} for some envs only. read_at: env steps at which the summary also reads every label; headline:
# labels the overview's headline table, overview.png and curves.png show beside the algorithms' own (neither is a run
# setting: no run's digest depends on them).
#
# A label (sb3_diffrep.benchmark.profiles.Label): algo (its zoo YAML: our shipped one for the Diff-SR algorithms,
# rl_zoo3's otherwise; and its class), entry (a named entry function instead of the YAML: sac_loop, ppo_lstm),
# algorithm (the class, a dotted path), task (frame_stack / env_kwargs / env_wrapper over the shipped diffrep_sac
# entry's; null removes the key), drop_keys / drop_policy_kwargs (removed from the entry: the class default applies),
# overrides (constructor arguments over the entry; policy_kwargs merged key by key), description.
#
# A run is filed by the digest of its effective settings (sb3_diffrep.benchmark.spec): editing a label here gives its
# new runs a new folder, never mixing them with the runs on record.

quick:  # sized for a 2-core CPU (about an hour for diffrep_sac and sac; tqc/crossq add to it)
  envs: {Pendulum-v1: 8000, InvertedPendulum-v5: 10000, Reacher-v5: 10000, HalfCheetah-v5: 20000}
  seeds: 3
  eval_freq: 2000
  eval_episodes: 5
  window: 4000
  algos: [diffrep_sac, sac]

# State-based POMDPs (#25): velocities hidden, the last 3 observations stacked (zoo_hyperparams, *-MaskedVel-v5), against
# SAC, CrossQ and RecurrentPPO; the standard profile's protocol (docs/results/pomdp.md).
pomdp:
  envs: {HalfCheetah-MaskedVel-v5: 50000, Hopper-MaskedVel-v5: 50000, Walker2d-MaskedVel-v5: 50000, Ant-MaskedVel-v5: 50000}
  seeds: 3
  eval_freq: 5000
  eval_episodes: 10
  window: 10000
  labels:
    diffrep_sac: {algo: diffrep_sac, description: "DiffRepSAC, the shipped zoo entry (3-frame history)"}
    sac: {algo: sac, description: "SB3 SAC, rl_zoo3's entry (-v4) with the same 3-frame history"}
    crossq:
      algo: crossq
      drop_policy_kwargs: [net_arch]
      description: "sb3-contrib CrossQ, rl_zoo3's entry without its net_arch: CrossQ's default critic (1024 wide), the same
        3-frame history"
    ppo_lstm:
      algo: ppo_lstm
      entry: ppo_lstm
      algorithm: sb3_contrib.ppo_recurrent.ppo_recurrent.RecurrentPPO
      task: {frame_stack: null}
      description: "sb3-contrib RecurrentPPO (MlpLstmPolicy), rl_zoo3's recurrent MuJoCo settings with one env, rollouts of
        2048 steps, minibatches of 128; no frame stack (its LSTM carries the history)"
    # The ablations of DiffRepSAC's history and target.
    diffrep_sac_history1:
      {algo: diffrep_sac, task: {frame_stack: null}, description: "DiffRepSAC, the shipped entry without a history"}
    diffrep_sac_history5:
      {algo: diffrep_sac, task: {frame_stack: 5}, description: "DiffRepSAC, the shipped entry with a 5-frame history"}
    diffrep_sac_diffuse_stack:
      algo: diffrep_sac
      overrides: {policy_kwargs: {stacked_frames: 1}}
      description: "DiffRepSAC, the shipped entry diffusing the whole stacked next observation (3 frames) instead of its
        newest frame"
    diffrep_sac_critic_psi:
      algo: diffrep_sac
      overrides: {critic_trains_psi: true}
      description: "DiffRepSAC, the shipped entry with the critic's TD gradient into ψ (critic_trains_psi=True, the fully
        observed entries' [bench] setting)"
    diffrep_crossq:
      algo: diffrep_crossq
      drop_policy_kwargs: [net_arch]
      description: "DiffRepCrossQ, the shipped entry without its net_arch: CrossQ's default critic (1024 wide), as the
        crossq label, 3-frame history"
  budgets: {crossq: 20000, diffrep_crossq: 20000, ppo_lstm: 200000}

# The paper's protocol on the Gymnasium v5 versions of its MBBL tasks (docs/guide/rl_zoo.md), DiffRepSAC with the
# reference code's SAC loop (REFERENCE_SAC_KWARGS["neurips2024"] less its gamma) and ψ out of the critic's gradient.
paper:
  envs:
    {HalfCheetah-v5: 200000, Reacher-v5: 200000, Humanoid-v5: 200000, SlimHumanoid-v5: 200000, Ant-v5: 200000,
     Hopper-v5: 200000, Walker2d-v5: 200000}
  seeds: 4
  eval_freq: 5000
  eval_episodes: 10
  window: 10000
  algos: [diffrep_sac, sac, tqc, crossq]
  algo_overrides:
    diffrep_sac:
      {learning_starts: 25000, ent_coef: auto_0.1, target_update_interval: 2, batch_size: 256, critic_trains_psi: false}

# The MuJoCo suite against SAC (zoo entry; both algorithms also with the 2024 reference loop), CrossQ and TD3
# (docs/results/standard.md); CrossQ's and TD3's families at 20K (CrossQ's cost on a CPU).
standard:
  envs: {HalfCheetah-v5: 50000, Hopper-v5: 50000, Walker2d-v5: 50000, Ant-v5: 50000}
  seeds: 3
  eval_freq: 5000
  eval_episodes: 10
  window: 10000
  labels:
    diffrep_sac:
      algo: diffrep_sac
      description: "DiffRepSAC, the shipped zoo entry (its SAC loop is rl_zoo3's SAC entry's: warm-up 10K, initial
        temperature 1, target update every step; the critic's TD gradient trains ψ too, critic_trains_psi=True)"
    diffrep_sac_psi_detached:
      algo: diffrep_sac
      drop_keys: [critic_trains_psi]
      description: "DiffRepSAC, the shipped entry with ψ out of the critic's gradient (the library default
        critic_trains_psi=False, as both state-based reference codes): the shipped entry until it set critic_trains_psi
        ([bench], 0.2.0; #13 part 4)"
    diffrep_sac_loop2024:
      algo: diffrep_sac
      drop_keys: [critic_trains_psi]
      overrides: {learning_starts: 25000, ent_coef: auto_0.1, target_update_interval: 2, batch_size: 256}
      description: "DiffRepSAC, the shipped entry with the 2024 reference code's SAC loop (warm-up 25K, initial
        temperature 0.1, target update every 2nd step) and ψ out of the critic's gradient: the shipped entry in 0.1.x (#13
        part 4)"
    sac_loop2024:
      algo: sac
      entry: sac_loop
      algorithm: sb3_diffrep.benchmark.algorithms.RunIntervalSAC
      description: "SB3 SAC with the 2024 reference code's SAC loop (as diffrep_sac_loop2024), target updates counted over
        the run (RunIntervalSAC)"
    diffrep_sac_frozen_psi:
      algo: diffrep_sac
      drop_keys: [critic_trains_psi]
      overrides: {representation_updates: 0}
      description: "DiffRepSAC, the shipped entry with ψ frozen at its random initialisation: the critic is linear on
        random features of (s, a) (#13 part 4)"
    sac: {algo: sac, description: "SB3 SAC, rl_zoo3's entry (-v4)"}
    crossq:
      algo: crossq
      drop_policy_kwargs: [net_arch]
      description: "sb3-contrib CrossQ, rl_zoo3's entry without its net_arch: CrossQ's default critic (1024 wide)"
    crossq_zoo: {algo: crossq, description: "sb3-contrib CrossQ, rl_zoo3's entry (2048-wide critic)"}
    td3: {algo: td3, description: "SB3 TD3, rl_zoo3's entry (-v4)"}
    diffrep_td3: {algo: diffrep_td3, description: "DiffRepTD3, the shipped entry (sb3_diffrep/zoo_hyperparams/diffrep_td3.yml)"}
    diffrep_crossq:
      algo: diffrep_crossq
      drop_policy_kwargs: [net_arch]
      description: "DiffRepCrossQ, the shipped entry without its net_arch: CrossQ's default critic (1024 wide), as the
        crossq label"
    diffrep_crossq_pretrain5k:
      algo: diffrep_crossq
      drop_policy_kwargs: [net_arch]
      overrides: {representation_pretrain_steps: 5000, policy_kwargs: {net_arch: {pi: [256, 256], qf: [1024, 1024]}}}
      description: "as diffrep_crossq, ψ pre-trained by 5000 score-matching updates on the warm-up transitions (#15)"
    diffrep_crossq_pretrain5k_rff32_int3:
      algo: diffrep_crossq
      drop_policy_kwargs: [net_arch]
      overrides:
        representation_pretrain_steps: 5000
        representation_interval: 3
        policy_kwargs: {net_arch: {pi: [256, 256], qf: [1024, 1024]}, rff_dim: 32}
      description: "as diffrep_crossq_pretrain5k with 32 RFF features and ψ updated every 3rd gradient step: CrossQ's
        arithmetic per step (docs/perf-notes.md)"
    diffrep_crossq_pretrain5k_e2e:
      algo: diffrep_crossq
      drop_policy_kwargs: [net_arch]
      overrides:
        representation_pretrain_steps: 5000
        critic_trains_psi: true
        policy_kwargs: {net_arch: {pi: [256, 256], qf: [1024, 1024]}}
      description: "as diffrep_crossq_pretrain5k with the critic's TD gradient into ψ (critic_trains_psi=True): end to end
        (#15)"
  budgets:
    {crossq: 20000, diffrep_crossq: 20000, diffrep_crossq_pretrain5k: 20000, diffrep_crossq_pretrain5k_rff32_int3: 20000,
     diffrep_crossq_pretrain5k_e2e: {HalfCheetah-v5: 20000}, td3: 20000, diffrep_td3: 20000,
     crossq_zoo: {HalfCheetah-v5: 20000}}

# The paper's budget (#40): 200K env steps, evaluation every 5K with 10 deterministic episodes, the paper's statistic
# over the last 10K (Table 1; µLV-Rep's velocity-masked tasks). POMDP in the authors' setting: DiffRepSAC with the
# critic's TD gradient into ψ (their POMDP code: back_critic_grad / back_q2feat) against SAC on the same 3-frame
# history, and RecurrentPPO (its 200K runs of the pomdp profile, the same settings and digest). MDP: the shipped
# HalfCheetah-v5 entry against SAC. Then the shipped masked default on masked HalfCheetah and CrossQ to 100K.
paper_budget:
  envs: {HalfCheetah-MaskedVel-v5: 200000, Walker2d-MaskedVel-v5: 200000, HalfCheetah-v5: 200000}
  seeds: 3
  eval_freq: 5000
  eval_episodes: 10
  window: 10000
  read_at: [50000, 100000]  # the 200K runs read at the budgets of the earlier campaigns and CrossQ's
  headline: [diffrep_sac_critic_psi]  # item 1's subject (the authors' POMDP setting) beside the shipped entry
  labels:
    diffrep_sac_critic_psi:
      algo: diffrep_sac
      overrides: {critic_trains_psi: true}
      description: "DiffRepSAC, the shipped masked entry with the critic's TD gradient into ψ (critic_trains_psi=True:
        the authors' POMDP setting), 3-frame history"
    sac: {algo: sac, description: "SB3 SAC, rl_zoo3's entry (-v4), with the task's 3-frame history where masked"}
    ppo_lstm:
      algo: ppo_lstm
      entry: ppo_lstm
      algorithm: sb3_contrib.ppo_recurrent.ppo_recurrent.RecurrentPPO
      task: {frame_stack: null}
      description: "sb3-contrib RecurrentPPO (MlpLstmPolicy), as the pomdp profile's label (its runs on record)"
    diffrep_sac:
      algo: diffrep_sac
      description: "DiffRepSAC, the shipped entry (HalfCheetah-v5: critic_trains_psi=True; masked: False, 3-frame
        history)"
    crossq:
      algo: crossq
      drop_policy_kwargs: [net_arch]
      description: "sb3-contrib CrossQ, rl_zoo3's entry without its net_arch: CrossQ's default critic (1024 wide)"
  budgets:
    diffrep_sac_critic_psi: {HalfCheetah-MaskedVel-v5: 200000, Walker2d-MaskedVel-v5: 200000}
    ppo_lstm: {HalfCheetah-MaskedVel-v5: 200000, Walker2d-MaskedVel-v5: 200000}
    # masked: the shipped default (critic_trains_psi false) against diffrep_sac_critic_psi on both tasks, the rule's two
    diffrep_sac: {HalfCheetah-v5: 200000, HalfCheetah-MaskedVel-v5: 200000, Walker2d-MaskedVel-v5: 200000}
    crossq: {HalfCheetah-v5: 100000}

# The paper_budget profile (#40) in the form the campaign's worktree (commit 7a27a02) reads, with the one change of
# main's profile since then that adds runs (418ef17: the shipped masked diffrep_sac on Walker2d-MaskedVel-v5 too, so
# that the masked entries' default is decided on both tasks). 7a27a02's loader refuses main's profiles.yml (its
# read_at key came later), so the campaign's item 3 runs with this file:
#
#   scripts/campaign.sh paper_budget run diffrep_sac --profile-file "$PWD/scripts/profiles/paper_budget_7a27a02.yml" --jobs 1
#
# Every run it shares with the shipped profile has the same settings and digest (the same folder, the same checkpoints).
paper_budget:
  envs: {HalfCheetah-MaskedVel-v5: 200000, Walker2d-MaskedVel-v5: 200000, HalfCheetah-v5: 200000}
  seeds: 3
  eval_freq: 5000
  eval_episodes: 10
  window: 10000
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
    diffrep_sac: {HalfCheetah-v5: 200000, HalfCheetah-MaskedVel-v5: 200000, Walker2d-MaskedVel-v5: 200000}
    crossq: {HalfCheetah-v5: 100000}

#!/bin/bash
# A long campaign of one benchmark profile as it runs on this project's machines: from a git worktree at a fixed
# commit (so that work on main never changes the code it measures), two single-threaded runs at a time, checkpoints
# outside the checkout, each finished run copied into docs/results/<profile>/runs/ and committed as it lands.
#
#   git worktree add ../campaign-paper_budget <commit>
#   scripts/campaign.sh paper_budget seed        # main's finished runs -> the worktree's out folder (a new machine)
#   nohup scripts/campaign.sh paper_budget run sac --envs HalfCheetah-v5 --jobs 2 > sac.log 2>&1 &
#   scripts/campaign.sh paper_budget sync        # finished runs -> docs/results/paper_budget/runs, then:
#   python -m sb3_diffrep.benchmark --profile paper_budget --summarize --out docs/results/paper_budget
#
# A run resumes from its newest checkpoint (every 10K env steps, CHECKPOINT_FREQ) when the same command is given
# again after a stop. Paths: WORKTREE, OUT, CHECKPOINTS, VENV (defaults below).
set -euo pipefail
main=$(cd "$(dirname "$0")/.." && pwd)
profile=${1:?usage: campaign.sh PROFILE seed | run LABEL... [benchmark options] | sync}
command=${2:?usage: campaign.sh PROFILE seed | run LABEL... [benchmark options] | sync}
shift 2
WORKTREE=${WORKTREE:-$main/../campaign-$profile}
OUT=${OUT:-$main/../campaign-$profile-out}
CHECKPOINTS=${CHECKPOINTS:-$main/../checkpoints/$profile}
CHECKPOINT_FREQ=${CHECKPOINT_FREQ:-10000}
VENV=${VENV:-$main/.venv}
results=$main/docs/results/$profile/runs

# Copy the finished runs (csv, json, done mark last) of one results folder into another, keeping what is there.
copy_finished() {
  local from=$1 to=$2 done folder seed target
  for done in "$from"/*/*/seed*.done; do
    [ -e "$done" ] || continue
    folder=$(dirname "$done") seed=$(basename "$done" .done)
    target=$to/$(basename "$(dirname "$folder")")/$(basename "$folder")
    [ -e "$target/$seed.done" ] && continue
    mkdir -p "$target"
    cp "$folder/$seed.csv" "$folder/$seed.json" "$target/"
    cp "$done" "$target/"
    echo "new: ${target#"$to"/} $seed"
  done
}

case $command in
seed)
  mkdir -p "$OUT/runs"
  copy_finished "$results" "$OUT/runs"
  ;;
run)
  labels=()
  while [ $# -gt 0 ] && [ "${1#--}" = "$1" ]; do labels+=("$1"); shift; done
  cd "$WORKTREE"
  # shellcheck disable=SC1091
  . "$VENV/bin/activate"
  export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
  exec python -m sb3_diffrep.benchmark --profile "$profile" --labels "${labels[@]}" --threads 1 \
    --checkpoint-freq "$CHECKPOINT_FREQ" --out "$OUT" --checkpoint-dir "$CHECKPOINTS" "$@"
  ;;
sync)
  mkdir -p "$results"
  copy_finished "$OUT/runs" "$results"
  ;;
*)
  echo "unknown command $command (seed, run, sync)" >&2
  exit 2
  ;;
esac

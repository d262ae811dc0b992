#!/bin/bash
# The #25 POMDP campaign as it runs on this project's machines: from a git worktree at the profile's fixed commit
# (b935576, the label-keyed 0.2 layout), so that refactors on main never change the code it measures.
#
#   git worktree add ../campaign b935576
#   scripts/pomdp_campaign.sh seed                      # main's finished runs -> the worktree's out folder (old layout)
#   nohup scripts/pomdp_campaign.sh run crossq --envs Walker2d-MaskedVel-v5 > crossq.log 2>&1 &   # two at a time
#   scripts/pomdp_campaign.sh sync                      # finished runs -> docs/results/pomdp (migrated), then:
#   python -m sb3_diffrep.benchmark --profile pomdp --summarize --out docs/results/pomdp --reference docs/results/standard
#
# "seed" first on a new machine: the old code skips a run only if its out folder holds it finished. Runs resume from
# their checkpoints (CHECKPOINTS) after a stop. Paths: WORKTREE, OUT, CHECKPOINTS, VENV (defaults below).
set -euo pipefail
main=$(cd "$(dirname "$0")/.." && pwd)
WORKTREE=${WORKTREE:-$main/../campaign}
OUT=${OUT:-$main/../campaign-out}
CHECKPOINTS=${CHECKPOINTS:-$main/../checkpoints/pomdp}
VENV=${VENV:-$main/.venv}
results=$main/docs/results/pomdp/runs
command=${1:?usage: pomdp_campaign.sh seed | run LABEL... --envs ENV... | sync}
shift
case $command in
seed)
  for folder in "$results"/*/*@*; do
    env=$(basename "$(dirname "$folder")") label=$(basename "$folder")
    mkdir -p "$OUT/runs/$env/${label%@*}"
    for done in "$folder"/seed*.done; do
      seed=$(basename "$done" .done)
      cp -n "$folder/$seed.csv" "$folder/$seed.json" "$done" "$OUT/runs/$env/${label%@*}/"
    done
  done
  ;;
run)
  labels=()
  while [ $# -gt 0 ] && [ "$1" != "--envs" ]; do labels+=("$1"); shift; done
  cd "$WORKTREE"
  # shellcheck disable=SC1091
  . "$VENV/bin/activate"
  export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
  exec python -m sb3_diffrep.benchmark --profile pomdp --labels "${labels[@]}" "$@" --seeds 3 --threads 1 \
    --out "$OUT" --checkpoint-dir "$CHECKPOINTS"
  ;;
sync)
  cd "$main"
  for done in "$OUT"/runs/*/*/seed*.done; do
    folder=$(dirname "$done") seed=$(basename "$done" .done)
    env=$(basename "$(dirname "$folder")") label=$(basename "$folder")
    if compgen -G "$results/$env/$label@*/$seed.done" > /dev/null; then continue; fi
    mkdir -p "$results/$env/$label"
    cp "$folder/$seed.csv" "$folder/$seed.json" "$done" "$results/$env/$label/"
    echo "new: $env $label $seed"
  done
  "$VENV/bin/python" scripts/migrate_results_layout.py docs/results/pomdp
  ;;
*)
  echo "unknown command $command (seed, run, sync)" >&2
  exit 2
  ;;
esac

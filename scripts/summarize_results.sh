#!/bin/bash
# Rewrite every summary, overview table and figure under docs/results/ from the committed runs (summary.md,
# curves_<env>*.png; overview.md, overview.png, curves*.png with the [results] extra), one command per campaign.
# Nothing here is typed by hand: a new run in docs/results/<campaign>/runs/ changes the pages by this command.
#
#   scripts/summarize_results.sh            # every campaign
#   scripts/summarize_results.sh pomdp      # some (pomdp's price of partial observability reads standard's runs)
set -euo pipefail
cd "$(dirname "$0")/.."
results=docs/results
summarize() { python -m sb3_diffrep.benchmark --summarize --out "$results/$1" "${@:2}"; }
campaigns=("$@")
[ ${#campaigns[@]} -gt 0 ] || campaigns=(standard pomdp quick fetch_reach paper_budget)
for name in "${campaigns[@]}"; do
  case $name in
    pomdp) summarize pomdp --profile pomdp --reference "$results/standard" ;;
    fetch_reach) summarize fetch_reach --algos diffrep_sac sac ;;  # no profile: the two labels of its runs
    *) summarize "$name" --profile "$name" ;;
  esac
done

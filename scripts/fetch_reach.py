"""
FetchReach-v4 with HER: DiffRepSAC (shipped zoo entry) against SB3 SAC (the zoo's SAC FetchReach entry), trained with
the RL zoo, evaluated on a separate env every --eval-freq steps (deterministic, success rate over --eval-episodes).

    python scripts/fetch_reach.py --steps 6000 --seeds 0 1 2 --out /tmp/fetch
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import rl_zoo3
import yaml


def sac_config(path: Path) -> None:
    """The zoo's SAC FetchReach-v1 entry under the v4 id (rl_zoo3 2.9 ships no v4 key)."""
    entries = yaml.safe_load((Path(rl_zoo3.__file__).parent / "hyperparams" / "sac.yml").read_text())
    path.write_text(yaml.safe_dump({"FetchReach-v4": entries["FetchReach-v1"]}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--eval-freq", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--algos", nargs="+", default=["diffrep_sac", "sac"])
    parser.add_argument("--out", default="fetch_reach")
    args = parser.parse_args()
    out = Path(args.out)
    conf = Path(tempfile.mkdtemp()) / "sac_fetch.yml"
    sac_config(conf)
    for algo in args.algos:
        for seed in args.seeds:
            folder = out / algo / f"seed{seed}"
            if (folder / "done").exists():
                continue
            command = [sys.executable, "-m", "sb3_diffrep.zoo", "train", "--algo", algo, "--env", "FetchReach-v4"]
            command += ["-n", str(args.steps), "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes)]
            command += ["--seed", str(seed), "-f", str(folder), "--verbose", "0"] + (
                ["-conf", str(conf)] if algo == "sac" else []
            )
            subprocess.run(command, check=True)
            (folder / "done").touch()
    print(f"FetchReach-v4, success rate ({args.eval_episodes} deterministic episodes) by env step")
    for algo in args.algos:
        rows = []
        for seed in args.seeds:
            (path,) = (out / algo / f"seed{seed}").rglob("evaluations.npz")
            data = np.load(path)
            rows.append(data["successes"].mean(axis=1))
            steps = data["timesteps"]
        table = np.array(rows)
        cells = [f"{step}: {m:.2f}±{s:.2f}" for step, m, s in zip(steps, table.mean(0), table.std(0), strict=True)]
        print(f"{algo:12s} " + "  ".join(cells))


if __name__ == "__main__":
    main()

"""Does the network of auto's winner matter on Acrobot-v1? (issue 30; docs/benchmarks.md, "The wide-network arm")

DDQN+EXPR with the run keys of an auto winner on Acrobot-v1 (the adapted discount 0.99, tau 0.005, the
observation scaling, epsilon over 7,500 steps), trained from scratch for the winner's 37,500 env steps with
the best of 20 greedy tests kept and a 20-episode greedy test at the end (``race_job`` with ``keep_best``, as
the race's final run), at auto's network ([64, 64], lr 1e-3, batch 64) and at the RL Zoo's Acrobot-v1 network
([256, 256], lr 6.3e-4, batch 128), seed by seed. Validation seeds only (10000 on): the suite's report seeds
are 0-500.

    python benchmarks/auto_network_probe.py --seeds 10000,10001,10002
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

BASE = {"batch_size": 64, "env": "scaled", "episodes": None, "epsilon_decay_steps": 7500, "eval_episodes": 10,
        "explore": "eg", "gamma": 0.99, "hidden": [64, 64], "lr": 0.001, "memory": "expr", "memory_base": "expr",
        "method": "ddqn", "obs_scale": [1.0, 1.0, 1.0, 1.0, 12.6, 28.3], "obs_shift": [0.0] * 6,
        "oua_decay_steps": 7500, "scaled_env": "Acrobot-v1", "seed": 0, "steps": 37500, "tau": 0.005}
VARIANTS = {"auto [64, 64], lr 1e-3, b64": {},
            "Zoo [256, 256], lr 6.3e-4, b128": {"hidden": [256, 256], "lr": 6.3e-4, "batch_size": 128},
            "[256, 256], lr 1e-3, b64": {"hidden": [256, 256]}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="10000,10001,10002")
    p.add_argument("--variants", default=",".join(str(i) for i in range(2)),
                   help=f"indices into {list(VARIANTS)}")
    args = p.parse_args()
    import torch

    from selflearn.partA.auto.race import race_job

    torch.set_num_threads(1)
    names = [list(VARIANTS)[int(i)] for i in args.variants.split(",")]
    for seed in (int(s) for s in args.seeds.split(",")):
        for name in names:
            t = time.perf_counter()
            with tempfile.TemporaryDirectory() as d:
                r = race_job({"run": {**BASE, **VARIANTS[name], "seed": seed}, "checkpoint": d + "/c", "keep_best": 20,
                              "test_episodes": 20})
            print(json.dumps({"seed": seed, "network": name, "greedy_return": r["mean_return"],
                              "wall_s": round(time.perf_counter() - t)}), flush=True)


if __name__ == "__main__":
    main()

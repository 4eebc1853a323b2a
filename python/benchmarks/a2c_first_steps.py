"""Where A2C's early walking policies come from: Stable-Baselines3's A2C with
its defaults on ``BipedServo-v0`` (s4), its deterministic policy walked from
θ̇₀ = 1.25 at initialisation and after 25 env steps (5 updates of 5 steps).

Not run in CI (torch is large); the environment of ``peers.py``::

    .venv-peers/bin/python python/benchmarks/a2c_first_steps.py --seeds 10

Prints, per seed, the steps walked (of 5,500) and the first three actions
(in [−1, 1] units) of each run.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

from peers import GOAL, walk  # the judge's walk, the same for every learner


class Recording:
    """A model whose deterministic actions are kept (the first three)."""

    def __init__(self, model):
        self.model, self.first = model, []

    def predict(self, obs, deterministic=True):
        action, state = self.model.predict(obs, deterministic=deterministic)
        if len(self.first) < 3:
            self.first.append(np.round(action, 2).tolist())
        return action, state


def walk_recorded(model) -> tuple[int, list]:
    """Steps the deterministic policy walks from θ̇₀ = 1.25, its first actions."""
    r = Recording(model)
    return walk(r, seed=0, disturbed=False), r.first


def main() -> None:
    import stable_baselines3 as sb3
    import torch

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(1)
    walked = {"init": 0, "after 25": 0}
    for seed in range(1, args.seeds + 1):
        model = sb3.A2C("MlpPolicy", gym.make("BipedServo-v0", variant="s4"), seed=seed)
        s0, a0 = walk_recorded(model)
        model.learn(total_timesteps=25)
        s1, a1 = walk_recorded(model)
        walked["init"] += s0 >= GOAL
        walked["after 25"] += s1 >= GOAL
        print(f"seed {seed}: at init walks {s0} {a0}; after 25 env steps walks {s1} {a1}", flush=True)
    print(f"walk {GOAL}: at init {walked['init']}/{args.seeds}, "
          f"after 25 env steps {walked['after 25']}/{args.seeds}")


if __name__ == "__main__":
    main()

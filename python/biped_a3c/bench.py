"""Environment steps per second from Python: ``python -m biped_a3c.bench``.

Steps the single environment (``BipedEnv.step`` in a Python loop) and the
vector environment (``BipedVectorEnv.step``, all walkers in one call into
Rust), resetting at episode ends, and prints one JSON object per
configuration. Actions: ``random`` (uniform in the box: most episodes fall
within a few steps, and a fall costs less simulation than a step) or
``walk`` (the constant action (0, 1): every step a full swing, episodes
truncated at 150).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from biped_a3c import BipedEnv, BipedVectorEnv


def action_table(kind: str, shape: tuple[int, ...], n: int) -> np.ndarray:
    if kind == "walk":
        a = np.zeros((n, *shape))
        a[..., 1] = 1.0
        return a
    return np.random.default_rng(0).uniform(-1, 1, (n, *shape))


def result(env: str, hip: str, actions: str, n: int, steps: int, episodes: int, dt: float):
    return {
        "env": env,
        "hip": hip,
        "actions": actions,
        "num_envs": n,
        "steps": steps,
        "episodes_ended": episodes,
        "mean_episode_steps": steps / max(episodes, 1),
        "steps_per_s": steps / dt,
    }


def single(hip: str, kind: str, seconds: float) -> dict:
    env = BipedEnv(hip=hip)
    actions = action_table(kind, env.action_space.shape, 256)
    env.reset(seed=0)
    steps, episodes, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            steps += 1
            if term or trunc:
                episodes += 1
                env.reset()
    return result("single", hip, kind, 1, steps, episodes, time.perf_counter() - t0)


def vector(hip: str, kind: str, n: int, seconds: float) -> dict:
    env = BipedVectorEnv(num_envs=n, hip=hip)
    actions = action_table(kind, env.action_space.shape, 16)
    env.reset(seed=0)
    done = np.zeros(n, dtype=bool)
    steps, episodes, calls, t0 = 0, 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = env.step(actions[calls % 16])
        calls += 1
        # next-step autoreset: a call after an end resets that walker
        # instead of stepping it; only real steps are counted
        steps += n - int(done.sum())
        done = term | trunc
        episodes += int(done.sum())
    return result("vector", hip, kind, n, steps, episodes, time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3.0, help="per configuration")
    p.add_argument("--hip", choices=["servo", "spring"], default="servo")
    p.add_argument("--actions", choices=["random", "walk"], default="random")
    p.add_argument("--num-envs", default="1,8,64,256", help="vector sizes, comma-separated")
    a = p.parse_args()
    print(json.dumps(single(a.hip, a.actions, a.seconds)), flush=True)
    for n in (int(x) for x in a.num_envs.split(",")):
        print(json.dumps(vector(a.hip, a.actions, n, a.seconds)), flush=True)


if __name__ == "__main__":
    main()

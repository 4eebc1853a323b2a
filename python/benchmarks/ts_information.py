"""What the previous step time ``T_s`` tells a policy that ``(θ, θ̇)`` does
not, on the servo robot (variant s4's extra input against s1's).

The servo strikes at a fixed inter-leg angle, so every step starts at
``θ = −α/2``: the state's ``θ`` is a constant. This walks the s4
environment with the constant action that walks best (a grid over the box)
plus the training's exploration noise (N(0, σ) in [−1, 1] units, σ = 0.1 as ``sigma_init``),
records each step start's ``(θ, θ̇, T_s)`` and reports ``θ``'s spread and
how much of ``T_s``'s variance a cubic in ``θ̇`` explains (R²), with and
without the noise. Needs only the package (``pip install ./python``)::

    python3 python/benchmarks/ts_information.py
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import biped_a3c  # noqa: F401  (registers the environments)

# the learner's observation scaling (agent.obs in configs/default.toml)
THETA = (-0.2, 0.1)
THETA_DOT = (1.0, 0.5)
STEP_TIME = (0.7, 0.2)


def gait(seed: int) -> np.ndarray:
    """The constant action (a 13 × 13 grid over the box) that walks the most
    steps over 10 training resets."""
    env = gym.make("BipedServo-v0", variant="s4", max_steps=150)
    best, most = np.zeros(2), -1
    for vp in np.linspace(-1, 1, 13):
        for vk in np.linspace(-1, 1, 13):
            a, total = np.array([vp, vk]), 0
            for e in range(10):
                env.reset(seed=seed * 7919 + e)
                while True:
                    _, r, terminated, truncated, _ = env.step(a)
                    total += r
                    if terminated or truncated:
                        break
            if total > most:
                best, most = a, total
    return best


def starts(center: np.ndarray, sigma: float, episodes: int, seed: int) -> np.ndarray:
    """Rows ``(θ, θ̇, T_s, a_p, a_k, θ̇', T')`` of every step start after
    the first: the state, the action taken there, and the next step start's
    ``θ̇`` and step time (nan after a fall)."""
    env = gym.make("BipedServo-v0", variant="s4", max_steps=150)
    rng = np.random.default_rng(seed)
    rows = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed * 100_003 + e)
        first = True
        while True:
            state = [
                obs[0] * THETA[1] + THETA[0],
                obs[1] * THETA_DOT[1] + THETA_DOT[0],
                obs[2] * STEP_TIME[1] + STEP_TIME[0],
            ]
            action = np.clip(center + rng.normal(0.0, sigma, size=2), -1.0, 1.0)
            obs, _, terminated, truncated, _ = env.step(action)
            after = [np.nan, np.nan] if terminated else [
                obs[1] * THETA_DOT[1] + THETA_DOT[0],
                obs[2] * STEP_TIME[1] + STEP_TIME[0],
            ]
            if not first:
                rows.append(state + list(action) + after)
            first = False
            if terminated or truncated:
                break
    return np.array(rows)


def r2_quadratic(x: np.ndarray, y: np.ndarray) -> float:
    """R² of a least-squares quadratic (with cross terms) in the columns of x."""
    cols = [np.ones(len(x))] + [x[:, i] for i in range(x.shape[1])]
    cols += [x[:, i] * x[:, j] for i in range(x.shape[1]) for j in range(i, x.shape[1])]
    a = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return 1.0 - np.var(y - a @ coef) / np.var(y)


def r2_cubic(x: np.ndarray, y: np.ndarray) -> float:
    fit = np.polyval(np.polyfit(x, y, 3), x)
    return 1.0 - np.var(y - fit) / np.var(y)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    center = gait(args.seed)
    print(f"constant action (in [-1, 1] units): V_p {center[0]:+.3f}, V_k {center[1]:+.3f}\n")
    print(
        "| exploration σ | step starts | std θ (rad) | std θ̇ (rad/s) | std T_s (s) "
        "| R² of T_s on a cubic in θ̇ | R² of the next θ̇ on (θ̇, a) | on (θ̇, a, T_s) "
        "| R² of the step's time on (θ̇, a) | on (θ̇, a, T_s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for sigma in (0.0, 0.1, 0.2):
        s = starts(center, sigma, args.episodes, args.seed)
        go = s[~np.isnan(s[:, 5])]
        without, with_ts = go[:, [1, 3, 4]], go[:, [1, 2, 3, 4]]
        fits = [
            f"{r2_quadratic(x, go[:, k]):.4f}" if sigma > 0 else "–"
            for k in (5, 6)
            for x in (without, with_ts)
        ]
        print(
            f"| {sigma} | {len(s):,} | {s[:, 0].std():.2e} | {s[:, 1].std():.4f} | "
            f"{s[:, 2].std():.4f} | {r2_cubic(s[:, 1], s[:, 2]):.4f} | " + " | ".join(fits) + " |"
        )


if __name__ == "__main__":
    main()

"""The peers on the same robot: Stable-Baselines3's PPO, A2C and SAC on
``BipedServo-v0`` (variant s4), beside ``biped train`` (3 worker processes)
and ``biped train --in-process``, in one run on one machine.

Not run in CI (torch is large). Its environment, once, from the
repository's root::

    python3 -m venv .venv-peers
    .venv-peers/bin/pip install -r python/benchmarks/requirements.txt ./python

then, with a release build of ``biped``::

    cargo build --release -p biped
    .venv-peers/bin/python python/benchmarks/peers.py --seeds 10 --out runs/peers

Every learner is judged as the project's judge judges (``configs/default.toml``:
``judge_every = 5``): after every 5th training episode, the deterministic
policy walks from θ̇₀ = 1.25 without disturbances (a peer's weights that have
not changed since its last judgement are not judged again), and the first one
that walks 5,500 steps ends the run. Measured to that policy: env steps, episodes, wall
seconds (the whole command for ``biped``, process start to exit; for the
peers, the learner's construction to the walking judgement). A ``biped``
run's env steps are its summary's ``solved_env_steps``: the steps in the
gradients applied to the weights that walked (the server's judge walks them
on its own thread while the workers go on, and ``steps``, kept as
``env_steps_to_stop``, counts those too). Then the run's
model (the walking one, or the last one when the budget ran out) walks under
the ``heavy`` disturbances (σ 0.1 rad/s on θ̇⁺, 20 % on the push) from θ̇₀ =
1.25, once per disturbance seed, up to 5,500 steps: through ``biped eval``
for the project's models, through the environment's ``velocity_noise`` and
``push_noise`` (the same model of the disturbances, another random stream) for
the peers'.

Each peer runs with its library's defaults and with one documented tuning
(``TUNINGS``); the project with ``configs/default.toml`` and with its one
tuning, ``configs/quick.toml`` (``PROJECT_CONFIGS``). Writes ``peers.json``, ``peers.md`` and ``peers.png`` to
``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import biped_a3c  # noqa: F401  (registers the environments)

GOAL = 5500
JUDGE_EVERY = 5
THETA_DOT0 = 1.25
HEAVY = {"velocity_noise": 0.10, "push_noise": 0.20}

#: One tuning per peer, each for a stated reason.
TUNINGS = {
    # PPO's default rollout is 2,048 steps: its policy changes, and can be
    # judged, only that often. 256-step rollouts in minibatches of 64.
    "PPO": {"n_steps": 256, "batch_size": 64},
    # A2C's default Gaussian starts at σ = 1 on a [−1, 1] box, where most
    # samples clip; the project's starts at σ = 0.1 (log σ = −2.3).
    "A2C": {"policy_kwargs": {"log_std_init": -2.3}},
    # SAC's default acts at random for its first 100 steps; the project
    # learns from its first step.
    "SAC": {"learning_starts": 0},
}


def walk(policy, seed: int, disturbed: bool) -> int:
    """Steps the deterministic ``policy`` walks from θ̇₀ = 1.25 (at most GOAL)."""
    kwargs = HEAVY if disturbed else {}
    env = gym.make("BipedServo-v0", variant="s4", max_steps=GOAL, **kwargs)
    obs, _ = env.reset(seed=seed, options={"theta_dot0": THETA_DOT0})
    steps = 0
    while True:
        action, _ = policy.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        steps += int(reward)
        if terminated or truncated:
            return steps


def peer(algo: str, tuned: bool, seed: int, budget: int, wall_cap: float) -> dict:
    """One peer run: to the first walking judgement, or the budget."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import BaseCallback

    cls = getattr(sb3, algo)
    kwargs = TUNINGS[algo] if tuned else {}

    class Judge(BaseCallback):
        def __init__(self):
            super().__init__()
            self.episodes = 0
            self.judged_at = 0
            self.judged_updates = -1
            self.solved = None
            self.judgements = 0
            self.start = time.perf_counter()

        def _on_step(self) -> bool:
            dones = self.locals.get("dones")
            self.episodes += int(np.sum(dones)) if dones is not None else 0
            due = self.episodes // JUDGE_EVERY
            # the weights a judgement would see: unchanged since the last
            # judgement (PPO's do between its rollouts), no new verdict
            updates = getattr(self.model, "_n_updates", None)
            # the first judgement after the 5th episode, as the project's
            if due > self.judged_at and updates != self.judged_updates:
                self.judged_at = due
                self.judged_updates = updates
                self.judgements += 1
                if walk(self.model, seed=0, disturbed=False) >= GOAL:
                    self.solved = {
                        "env_steps": int(self.num_timesteps),
                        "episodes": self.episodes,
                        "wall_s": time.perf_counter() - self.start,
                    }
                    return False
            return time.perf_counter() - self.start < wall_cap

    env = gym.make("BipedServo-v0", variant="s4")
    judge = Judge()
    model = cls("MlpPolicy", env, seed=seed, verbose=0, **kwargs)
    judge.start = time.perf_counter()
    model.learn(total_timesteps=budget, callback=judge)
    wall = time.perf_counter() - judge.start
    heavy = [walk(model, seed=s, disturbed=True) for s in range(10)]
    return {
        "method": f"{algo} ({'tuned' if tuned else 'defaults'})",
        "seed": seed,
        "solved": judge.solved,
        "env_steps_run": int(model.num_timesteps),
        "wall_s_run": wall,
        "heavy": heavy,
    }


#: The peer the project's rows are tested against (the fewest env steps).
BEST_PEER = "A2C (defaults)"

#: The project's configs: its defaults, and its one tuning.
PROJECT_CONFIGS = {"defaults": "configs/default.toml", "tuned": "configs/quick.toml"}


def project(biped: str, in_process: bool, tuned: bool, seed: int, out: Path) -> dict:
    """One ``biped train`` run of ``PROJECT_CONFIGS`` with ``run.seed = seed``."""
    which = "tuned" if tuned else "defaults"
    config = PROJECT_CONFIGS[which]
    name = f"{'inproc' if in_process else 'train'}-{which}-seed{seed}"
    text = Path(config).read_text()
    for key, value in [
        ("name", f'"{name}"'),
        ("seed", str(seed)),
        ("dir", f'"{(out / "project").resolve()}"'),
    ]:
        # the [run] table's own line (`key = value   # comment`)
        pattern = re.compile(rf"^{key} = \S+", re.MULTILINE)
        if not pattern.search(text):
            raise SystemExit(f"{config}: no `{key} = ...` line to set the run's {key} from")
        text = pattern.sub(f"{key} = {value}", text, count=1)
    cfg = out / "configs" / f"{name}.toml"
    cfg.parent.mkdir(parents=True, exist_ok=True)
    cfg.write_text(text)
    cmd = [biped, "train", "--config", str(cfg), "--json"]
    if in_process:
        cmd.append("--in-process")
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    run = out / "project" / name
    summary = json.loads((run / "summary.json").read_text())
    if summary.get("in_process", False) != in_process:
        raise SystemExit(f"{run}: the summary is not of the run this script started")
    heavy = []
    for s in range(10):
        r = subprocess.run(
            [biped, "eval", "--model", str(run / "model.safetensors"),
             "--disturbance", "heavy", "--seed", str(s), "--json",
             "--out", str(run / f"eval-heavy-{s}")],
            check=True, capture_output=True, text=True)
        heavy.append(int(json.loads(r.stdout)["steps_walked"]))
    solved = None
    if summary.get("solved_at") is not None:
        solved = {
            # the steps in the weights that walked; `steps` goes on counting
            # while the server's judge walks them (and the stop reaches the
            # workers)
            "env_steps": int(summary["solved_env_steps"]),
            "env_steps_to_stop": int(summary["steps"]),
            "episodes": int(summary["solved_at"]),
            "wall_s": wall,
            "wall_s_summary": float(summary["wall_s"]),
        }
    method = "biped train --in-process" if in_process else "biped train (3 workers)"
    return {
        "method": f"{method} ({which})",
        "seed": seed,
        "solved": solved,
        "env_steps_run": int(summary["steps"]),
        "wall_s_run": wall,
        "heavy": heavy,
    }


def med(xs):
    return statistics.median(xs) if xs else float("nan")


def mann_whitney_p(x: list[float], y: list[float]) -> float:
    """Two-sided p of the Mann–Whitney U test (normal approximation, mid
    ranks for ties): whether one sample tends to be larger than the other."""
    both = sorted([(v, 0) for v in x] + [(v, 1) for v in y])
    ranks = [0.0] * len(both)
    i = 0
    while i < len(both):
        j = i
        while j + 1 < len(both) and both[j + 1][0] == both[i][0]:
            j += 1
        for k in range(i, j + 1):
            ranks[k] = (i + j) / 2 + 1
        i = j + 1
    n1, n2 = len(x), len(y)
    u = sum(r for r, (_, g) in zip(ranks, both) if g == 0) - n1 * (n1 + 1) / 2
    sd = math.sqrt(n1 * n2 * (n1 + n2 + 1) / 12)
    return math.erfc(abs(u - n1 * n2 / 2) / sd / math.sqrt(2)) if sd > 0 else 1.0


def against(rows: list[dict], best: str) -> str:
    """Each project row against the peer `best`: its seeds' env steps to a
    walking policy, and its models' mean steps under heavy."""
    def of(m):
        rs = [r for r in rows if r["method"] == m]
        return ([r["solved"]["env_steps"] for r in rs if r["solved"]],
                [float(np.mean(r["heavy"])) for r in rs])
    peer_steps, peer_heavy = of(best)
    out = [
        f"| method | env steps to walk: median, against {best}'s | Mann–Whitney p | "
        f"heavy: median of the models' means, against {best}'s | Mann–Whitney p |",
        "|---|---|---|---|---|",
    ]
    for m in dict.fromkeys(r["method"] for r in rows):
        if not m.startswith("biped"):
            continue
        steps, heavy = of(m)
        out.append(
            f"| {m} | {med(steps):,.0f} against {med(peer_steps):,.0f} | "
            f"{mann_whitney_p(steps, peer_steps):.2f} | {med(heavy):,.0f} against "
            f"{med(peer_heavy):,.0f} | {mann_whitney_p(heavy, peer_heavy):.2f} |"
        )
    return "\n".join(out) + "\n"


def table(rows: list[dict]) -> str:
    methods = list(dict.fromkeys(r["method"] for r in rows))
    out = [
        "| method | walked | env steps to walk, median [min, max] | episodes, median | "
        "wall s to walk, median [min, max] | heavy: mean steps (of 5,500) | heavy: walks 5,500 |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in methods:
        rs = [r for r in rows if r["method"] == m]
        ok = [r["solved"] for r in rs if r["solved"]]
        steps = [s["env_steps"] for s in ok]
        wall = [s["wall_s"] for s in ok]
        eps = [s["episodes"] for s in ok]
        heavy = [h for r in rs for h in r["heavy"]]
        full = sum(h >= GOAL for h in heavy)

        def rng(xs, f):
            return f"{f(med(xs))} [{f(min(xs))}, {f(max(xs))}]" if xs else "–"

        out.append(
            f"| {m} | {len(ok)}/{len(rs)} | {rng(steps, lambda x: f'{x:,.0f}')} | "
            f"{med(eps):.0f} | {rng(wall, lambda x: f'{x:.2f}')} | "
            f"{np.mean(heavy):,.0f} | {full}/{len(heavy)} |"
        )
    return "\n".join(out) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.5))
    for ax, key, label in [
        (axes[0], "wall_s", "wall seconds to a walking policy"),
        (axes[1], "env_steps", "env steps to a walking policy"),
    ]:
        for i, m in enumerate(methods):
            ys = [r["solved"][key] for r in rows if r["method"] == m and r["solved"]]
            ax.scatter([i] * len(ys), ys, alpha=0.6)
            if ys:
                ax.hlines(med(ys), i - 0.3, i + 0.3, color="black")
        ax.set_yscale("log")
        ax.set_xticks(range(len(methods)), methods, rotation=35, ha="right")
        ax.set_title(label + " (bar: median)")
    ax = axes[2]
    for i, m in enumerate(methods):
        ys = [np.mean(r["heavy"]) for r in rows if r["method"] == m]
        ax.scatter([i] * len(ys), ys, alpha=0.6)
        ax.hlines(med(ys), i - 0.3, i + 0.3, color="black")
    ax.set_yscale("symlog", linthresh=10)
    ax.set_xticks(range(len(methods)), methods, rotation=35, ha="right")
    ax.set_title("heavy: each model's mean steps (of 5,500)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--biped", default="target/release/biped")
    ap.add_argument("--out", type=Path, default=Path("runs/peers"))
    ap.add_argument("--budget", type=int, default=30_000, help="a peer's most env steps")
    ap.add_argument("--wall-cap", type=float, default=180.0, help="a peer's most seconds")
    ap.add_argument("--only", default="", help="comma-separated methods to run (PPO,A2C,SAC,project)")
    ap.add_argument("--tables", action="store_true",
                    help="run nothing: write peers.md and peers.png again from --out's peers.json")
    args = ap.parse_args()
    if args.tables:
        rows = json.loads((args.out / "peers.json").read_text())
        write(rows, args.out)
        return
    if not os.access(args.biped, os.X_OK):
        sys.exit(f"{args.biped}: not an executable; build it with `cargo build --release -p biped`")
    args.out.mkdir(parents=True, exist_ok=True)
    only = {x for x in args.only.split(",") if x}
    rows = []
    seeds = range(1, args.seeds + 1)
    jobs = []
    if not only or "project" in only:
        jobs += [("project", (ip, tuned), s) for ip in (False, True) for tuned in (False, True)
                 for s in seeds]
    for algo in ("PPO", "A2C", "SAC"):
        if not only or algo in only:
            jobs += [(algo, tuned, s) for tuned in (False, True) for s in seeds]
    for k, (what, flag, s) in enumerate(jobs, 1):
        t0 = time.perf_counter()
        if what == "project":
            r = project(args.biped, flag[0], flag[1], s, args.out)
        else:
            r = peer(what, flag, s, args.budget, args.wall_cap)
        rows.append(r)
        got = r["solved"]
        print(
            f"[{k}/{len(jobs)}] {r['method']} seed {s}: "
            + (f"walked after {got['env_steps']:,} env steps, {got['wall_s']:.2f} s"
               if got else f"did not walk in {r['env_steps_run']:,} env steps")
            + f"; heavy mean {np.mean(r['heavy']):,.0f}; {time.perf_counter() - t0:.1f} s",
            flush=True,
        )
        (args.out / "peers.json").write_text(json.dumps(rows, indent=1))
    write(rows, args.out)


def write(rows: list[dict], out: Path) -> None:
    md = table(rows)
    if any(r["method"] == BEST_PEER for r in rows):
        md += "\n" + against(rows, BEST_PEER)
    (out / "peers.md").write_text(md)
    plot(rows, out / "peers.png")
    print(md)


if __name__ == "__main__":
    main()

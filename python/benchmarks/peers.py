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

``--task robust`` runs the task that is left once the robot walks: the
project's ``configs/optimum/harsh.toml`` (S1, under harsh) against PPO, A2C
and SAC, tuned, trained on the same environment for the same env steps, all
walked under heavy and harsh beside the optimum by ``biped optimum`` (see
the section below). Writes ``robust.json``, ``robust.md`` and
``robust.png``::

    .venv-peers/bin/python python/benchmarks/peers.py --task robust --seeds 10 --only project --skip-walk --out runs/peers-robust
    .venv-peers/bin/python python/benchmarks/peers.py --task robust --seeds 10 --only PPO --jobs 2 --resume --out runs/peers-robust

A peer's env steps are the project's median unless ``--robust-steps`` gives
them; ``--skip-walk`` trains only, and a later ``--resume`` run (``--only
project`` with every project seed done trains nothing) walks every row of
robust.json::

    .venv-peers/bin/python python/benchmarks/peers.py --task robust --seeds 10 --only A2C --jobs 2 --resume --skip-walk --robust-steps 656926 --out runs/peers-robust
    .venv-peers/bin/python python/benchmarks/peers.py --task robust --seeds 2 --only SAC --jobs 2 --resume --skip-walk --robust-steps 656926 --out runs/peers-robust
    .venv-peers/bin/python python/benchmarks/peers.py --task robust --seeds 10 --only project --resume --out runs/peers-robust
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
from concurrent.futures import ProcessPoolExecutor, as_completed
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


def write_config(config: str, name: str, seed: int, out: Path) -> Path:
    """``config`` with the run's name, seed and directory set, under ``out``."""
    text = Path(config).read_text()
    for key, value in [
        ("name", f'"{name}"'),
        ("seed", str(seed)),
        ("dir", f'"{(out / "project").resolve()}"'),
    ]:
        # the [run] table's own line (`key = value   # comment`), added to
        # the table when the config leaves the key out
        pattern = re.compile(rf"^{key} = \S+", re.MULTILINE)
        if pattern.search(text):
            text = pattern.sub(f"{key} = {value}", text, count=1)
        elif re.search(r"^\[run\]$", text, re.MULTILINE):
            text = re.sub(r"^\[run\]$", f"[run]\n{key} = {value}", text, count=1, flags=re.MULTILINE)
        else:
            raise SystemExit(f"{config}: no [run] table to set the run's {key} in")
    cfg = out / "configs" / f"{name}.toml"
    cfg.parent.mkdir(parents=True, exist_ok=True)
    cfg.write_text(text)
    return cfg


def project(biped: str, in_process: bool, tuned: bool, seed: int, out: Path) -> dict:
    """One ``biped train`` run of ``PROJECT_CONFIGS`` with ``run.seed = seed``."""
    which = "tuned" if tuned else "defaults"
    config = PROJECT_CONFIGS[which]
    name = f"{'inproc' if in_process else 'train'}-{which}-seed{seed}"
    cfg = write_config(config, name, seed, out)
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


# --- The robust task (--task robust) ----------------------------------------
#
# The task that is left once the robot walks: walking far under harsh
# disturbances. The project trains with configs/optimum/harsh.toml (S1,
# under harsh, resets across the viable interval, episodes ending at a
# reward of 250); each peer trains on the same environment for the same env
# steps (the median of the project's runs). Every model is then walked under
# heavy and under harsh from θ̇₀ = 1.25 over 20 disturbance seeds, capped at
# 10⁶ steps, by `biped optimum --compare`, beside the optimum: a passage of
# 10⁶ steps is hours in Python, so a peer's deterministic policy is written
# as a table policy of TABLE_CELLS cells of θ̇ (its action at each centre;
# an S1 policy at a step start sees θ̇ alone) that `biped` walks. The same
# command gives each model's exact figure by the chain (docs/MODEL.md, "A
# learned controller's figure").

ROBUST_CONFIG = "configs/optimum/harsh.toml"
HARSH = {"velocity_noise": 0.15, "push_noise": 0.30}
ROBUST_ENV = {"variant": "s1", "max_steps": 250, "reset_theta_dot": (1.15, 2.1), **HARSH}
TABLE_CELLS = 16_000
ROBUST_SEEDS = 20
ROBUST_CAP = 1_000_000
TABLE_FORMAT = "biped-a3c/table/1"

#: On the robust task only, on top of TUNINGS: SAC's default, one gradient
#: step of 256 samples per env step, trains at about 50–100 env steps/s on
#: one core here, so the project's 657k env steps would take 2–4 h a seed.
#: One gradient step per 8 env steps (82k in all, as many as PPO's 103k
#: minibatch steps) keeps its networks, batch and learning rate.
ROBUST_EXTRA = {"SAC": {"train_freq": 8}}
ROBUST_NAMES = {"SAC": "SAC (tuned, 1 update / 8 steps)"}


def project_robust(biped: str, seed: int, out: Path) -> dict:
    """One ``biped train`` run of ``ROBUST_CONFIG`` with ``run.seed = seed``."""
    name = f"robust-seed{seed}"
    if (out / "project" / name).exists():
        raise SystemExit(f"{out / 'project' / name} exists: `biped train` would resume it, not train "
                         "anew; remove it, or keep it with --resume (robust.json holds its row)")
    cfg = write_config(ROBUST_CONFIG, name, seed, out)
    t0 = time.perf_counter()
    subprocess.run([biped, "train", "--config", str(cfg), "--json"], check=True,
                   stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    run = out / "project" / name
    summary = json.loads((run / "summary.json").read_text())
    return {
        "method": "biped train (3 workers)",
        "seed": seed,
        "env_steps": int(summary["steps"]),
        "wall_s": wall,
        "model": str(run / "model.safetensors"),
    }


def template(biped: str, out: Path) -> dict:
    """The robot and the θ̇ range of the optimum's table (``biped optimum``,
    level 0, no seeds): what a peer's table is written for."""
    from safetensors import safe_open

    where = out / "template"
    subprocess.run([biped, "optimum", "--disturbance", "harsh", "--max-level", "0",
                    "--seeds", "0", "--out", str(where)], check=True,
                   stdout=subprocess.DEVNULL)
    with safe_open(str(where / "policy.safetensors"), framework="numpy") as f:
        meta = json.loads(f.metadata()["biped"])
    if meta.get("format") != TABLE_FORMAT:
        raise SystemExit(f"{where}: not a table policy ({meta.get('format')!r})")
    return meta


def tabulate(policy, env, meta: dict, note: str, path: Path) -> None:
    """``policy``'s deterministic action at TABLE_CELLS centres of θ̇ on
    ``meta``'s range, through the environment's own observation and its own
    map of actions (each point checked against the step's ``info``)."""
    from safetensors.numpy import save_file

    lo, hi = float(meta["lo"]), float(meta["hi"])
    centres = lo + (np.arange(TABLE_CELLS) + 0.5) * (hi - lo) / TABLE_CELLS
    sim = env.unwrapped._sim
    obs = np.stack([sim.reset(float(t)) for t in centres])
    units, _ = policy.predict(obs, deterministic=True)
    units = np.clip(np.asarray(units, dtype=np.float64), -1.0, 1.0)
    w = meta["walker"]

    def physical(u, r):
        return r["lo"] + (u + 1.0) * 0.5 * (r["hi"] - r["lo"])

    vp, vk = physical(units[:, 0], w["vp"]), physical(units[:, 1], w["vk"])
    for i in range(0, TABLE_CELLS, TABLE_CELLS // 8):
        env.reset(options={"theta_dot0": float(centres[i])})
        _, _, _, _, info = env.step(units[i])
        if abs(info["vp"] - vp[i]) > 1e-12 or abs(info["vk"] - vk[i]) > 1e-12:
            raise SystemExit(f"the action map disagrees with the environment's at θ̇ {centres[i]}")
    head = dict(meta, cells=TABLE_CELLS, note=note)
    save_file({"vp": vp, "vk": vk}, str(path), metadata={"biped": json.dumps(head)})


def robust_name(algo: str) -> str:
    return ROBUST_NAMES.get(algo, f"{algo} (tuned)")


def peer_robust(algo: str, seed: int, steps: int, meta: dict, out: Path) -> dict:
    """One peer, tuned (``TUNINGS``), trained on the robust task for
    ``steps`` env steps; its policy written as a table."""
    import stable_baselines3 as sb3
    import torch

    torch.set_num_threads(1)  # one core per run; --jobs runs side by side
    env = gym.make("BipedServo-v0", **ROBUST_ENV)
    t0 = time.perf_counter()
    model = getattr(sb3, algo)("MlpPolicy", env, seed=seed, verbose=0, device="cpu",
                               **TUNINGS[algo], **ROBUST_EXTRA.get(algo, {}))
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    path = out / "peers" / f"{algo.lower()}-seed{seed}.safetensors"
    path.parent.mkdir(parents=True, exist_ok=True)
    tabulate(model, env, meta, f"peers.py: {robust_name(algo)}, seed {seed}, {steps} env steps under harsh", path)
    return {"method": robust_name(algo), "seed": seed, "env_steps": int(model.num_timesteps),
            "wall_s": wall, "model": str(path)}


def walk_all(biped: str, rows: list[dict], out: Path) -> None:
    """Each row's model under heavy and harsh: the simulator's mean over
    ROBUST_SEEDS seeds and the chain's figure, beside the optimum's."""
    models = [a for r in rows for a in ("--compare", r["model"])]
    for dist in ("heavy", "harsh"):
        where = out / f"optimum-{dist}"
        subprocess.run([biped, "optimum", "--disturbance", dist, "--seeds", str(ROBUST_SEEDS),
                        "--cap", str(ROBUST_CAP), "--out", str(where), *models],
                       check=True, stdout=subprocess.DEVNULL)
        rep = json.loads((where / "optimum.json").read_text())
        dp = rep["levels"][-1]["capped_mean"]
        by_model = {c["model"]: c for c in rep["compared"]}
        for r in rows:
            c = by_model[r["model"]]
            r[dist] = {"mean": c["mean"], "steps": c["steps"], "ratio": c["ratio"],
                       "chain": c["chain"]["capped_mean"] if c.get("chain") else None,
                       "chain_ratio": c.get("chain_ratio"), "optimum": dp}


def robust_table(rows: list[dict]) -> str:
    methods = list(dict.fromkeys(r["method"] for r in rows))
    ours = "biped train (3 workers)"
    out = [
        "| method | runs | env steps, median | wall s, median [min, max] | "
        "heavy: median of the models' means (chain), % of the optimum | p | "
        "harsh: median (chain), % of the optimum | p |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def col(rs, d):
        return [r[d]["mean"] for r in rs], [r[d]["chain"] for r in rs if r[d]["chain"] is not None]

    base = [r for r in rows if r["method"] == ours]
    for m in methods:
        rs = [r for r in rows if r["method"] == m]
        wall = [r["wall_s"] for r in rs]
        cells = []
        for d in ("heavy", "harsh"):
            sim, chain = col(rs, d)
            dp = rs[0][d]["optimum"]
            ref, ref_chain = col(base, d)
            p = "" if m == ours else (f"{mann_whitney_p(ref, sim):.3f}"
                                      + (f" ({mann_whitney_p(ref_chain, chain):.3f})" if chain and ref_chain else ""))
            cells += [f"{med(sim):,.0f} ({med(chain):,.0f}), {100 * med(sim) / dp:.1f} % "
                      f"({100 * med(chain) / dp:.1f} %)", p]
        out.append(
            f"| {m} | {len(rs)} | {med([r['env_steps'] for r in rs]):,.0f} | "
            f"{med(wall):.1f} [{min(wall):.1f}, {max(wall):.1f}] | " + " | ".join(cells) + " |"
        )
    dp = rows[0]
    out.append(f"\nThe optimum: heavy {dp['heavy']['optimum']:,.0f}, harsh {dp['harsh']['optimum']:,.1f} "
               f"(capped at {ROBUST_CAP:,}); means over disturbance seeds 0–{ROBUST_SEEDS - 1}; "
               "p: two-sided Mann–Whitney of the models' means against the project's "
               "(in brackets, of their chain figures).")
    return "\n".join(out) + "\n"


def robust_plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    for ax, d in zip(axes[:2], ("heavy", "harsh")):
        for i, m in enumerate(methods):
            ys = [100 * r[d]["ratio"] for r in rows if r["method"] == m]
            cs = [100 * r[d]["chain_ratio"] for r in rows if r["method"] == m and r[d]["chain_ratio"]]
            ax.scatter([i - 0.1] * len(ys), ys, alpha=0.6, color="C0",
                       label="seeds 0–19" if i == 0 else None)
            ax.scatter([i + 0.1] * len(cs), cs, alpha=0.6, marker="x", color="C1",
                       label="the chain" if i == 0 else None)
        ax.axhline(100, color="black", lw=0.8)
        ax.set_xticks(range(len(methods)), methods, rotation=25, ha="right")
        ax.set_ylabel("% of the optimum's mean first passage")
        ax.set_title(f"under {d}: each model")
        ax.legend()
    ax = axes[2]
    for i, m in enumerate(methods):
        ys = [r["wall_s"] for r in rows if r["method"] == m]
        ax.scatter([i] * len(ys), ys, alpha=0.6)
    ax.set_yscale("log")
    ax.set_xticks(range(len(methods)), methods, rotation=25, ha="right")
    ax.set_title("wall seconds to train")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def robust(args) -> None:
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    only = {x for x in args.only.split(",") if x}
    seeds = range(1, args.seeds + 1)
    rows_path = out / "robust.json"
    rows = json.loads(rows_path.read_text()) if args.resume and rows_path.exists() else []
    done = {(r["method"], r["seed"]) for r in rows}
    if not only or "project" in only:
        for s in seeds:
            if ("biped train (3 workers)", s) in done:
                continue
            r = project_robust(args.biped, s, out)
            rows.append(r)
            print(f"project seed {s}: {r['env_steps']:,} env steps, {r['wall_s']:.1f} s", flush=True)
            rows_path.write_text(json.dumps(rows, indent=1))
    ours = [r["env_steps"] for r in rows if r["method"] == "biped train (3 workers)"]
    steps = args.robust_steps or (int(med(ours)) if ours else 0)
    if steps <= 0:
        sys.exit("no project run to take the peers' env steps from: run the project first, or give --robust-steps")
    meta = template(args.biped, out)
    jobs = [(algo, s) for algo in ("PPO", "A2C", "SAC") if not only or algo in only
            for s in seeds if (robust_name(algo), s) not in done]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        runs = {pool.submit(peer_robust, algo, s, steps, meta, out): (algo, s) for algo, s in jobs}
        for f in as_completed(runs):
            r = f.result()
            rows.append(r)
            print(f"{r['method']} seed {r['seed']}: {r['env_steps']:,} env steps, "
                  f"{r['wall_s']:.1f} s", flush=True)
            rows_path.write_text(json.dumps(rows, indent=1))
    if args.skip_walk:
        return
    walk_all(args.biped, rows, out)
    rows_path.write_text(json.dumps(rows, indent=1))
    md = robust_table(rows)
    (out / "robust.md").write_text(md)
    robust_plot(rows, out / "robust.png")
    print(md)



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
    ap.add_argument("--task", choices=("walk", "robust"), default="walk",
                    help="walk: env steps to a first walking policy (the default); robust: "
                    "trained under harsh, walked under heavy and harsh beside the optimum")
    ap.add_argument("--robust-steps", type=int, default=0,
                    help="robust: each peer's env steps (0: the median of the project's runs)")
    ap.add_argument("--jobs", type=int, default=2,
                    help="robust: peer runs side by side, one core each")
    ap.add_argument("--skip-walk", action="store_true",
                    help="robust: train only (walk them later with --resume)")
    ap.add_argument("--resume", action="store_true",
                    help="robust: keep the runs already in --out's robust.json")
    ap.add_argument("--tables", action="store_true",
                    help="run nothing: write the tables and the plot again from --out's peers.json "
                    "(robust.json with --task robust)")
    args = ap.parse_args()
    if args.tables and args.task == "robust":
        rows = json.loads((args.out / "robust.json").read_text())
        (args.out / "robust.md").write_text(robust_table(rows))
        robust_plot(rows, args.out / "robust.png")
        return
    if args.tables:
        rows = json.loads((args.out / "peers.json").read_text())
        write(rows, args.out)
        return
    if not os.access(args.biped, os.X_OK):
        sys.exit(f"{args.biped}: not an executable; build it with `cargo build --release -p biped`")
    if args.task == "robust":
        robust(args)
        return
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

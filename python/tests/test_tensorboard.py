"""The event files `biped train` writes, read by TensorBoard's own reader
(its event accumulator), against the run's `metrics.jsonl`."""

from __future__ import annotations

import json
import pathlib
import subprocess

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

CONFIG = """[run]
name = "{name}"
seed = 3
dir = "{dir}"

[train]
episodes = {episodes}
workers = 2
judge_every = 10
judge_steps = 40
stop_when_solved = false
progress_hz = 5.0
"""


def train(biped_bin, tmp: pathlib.Path, name: str, extra: list[str], episodes: int):
    cfg = tmp / f"{name}.toml"
    cfg.write_text(CONFIG.format(name=name, dir=tmp, episodes=episodes))
    subprocess.run(
        [str(biped_bin), "train", "--config", str(cfg), *extra],
        check=True,
        capture_output=True,
        timeout=600,
    )
    run = tmp / name
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    judged = [json.loads(line) for line in (run / "judged.jsonl").read_text().splitlines()]
    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
    acc.Reload()
    return metrics, judged, acc


def curve(acc, tag):
    return [(e.step, e.value) for e in acc.Scalars(tag)]


TICK_TAGS = [
    "train/updates_per_s",
    "train/env_steps_per_s",
    "train/mean_reward",
    "policy/sigma_vp",
    "policy/sigma_vk",
    "loss/policy",
    "loss/critic",
    "loss/entropy",
]


@pytest.mark.parametrize("mode", ["in-process", "workers"])
def test_tensorboard_reads_every_episode_and_tick(biped_bin, tmp_path, mode):
    extra = ["--in-process"] if mode == "in-process" else ["--workers", "2"]
    metrics, judged, acc = train(biped_bin, tmp_path, f"tb-{mode}", extra, 60)
    tags = set(acc.Tags()["scalars"])
    for tag in ["episode/reward", "episode/steps", "judge/steps", *TICK_TAGS]:
        assert tag in tags, (tag, sorted(tags))
    # s4 (the default) has no Sa
    assert "policy/sigma_sa" not in tags
    # both ways the server's state counts each gradient's staleness
    assert "train/staleness" in tags
    assert curve(acc, "episode/reward") == [(m["episode"], pytest.approx(m["reward"])) for m in metrics]
    assert curve(acc, "episode/steps") == [(m["episode"], m["steps"]) for m in metrics]
    assert curve(acc, "judge/steps") == [(j["episode"], j["steps"]) for j in judged]
    sigma = [v for _, v in curve(acc, "policy/sigma_vp")]
    assert sigma and all(0.01 - 1e-6 <= s < 10 for s in sigma)
    rates = [v for _, v in curve(acc, "train/env_steps_per_s")]
    assert max(rates) > 0
    # the workers' loss terms arrived (a Gaussian's entropy at σ ~ 0.1 is
    # about −0.9 per action, never 0)
    assert all(v != 0 for _, v in curve(acc, "loss/entropy"))

"""BipedEnv against Gymnasium's checker, the simulator's own CLI, and bad
input."""

from __future__ import annotations

import json
import subprocess
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import biped_a3c
from biped_a3c import BipedEnv

VARIANTS = ["s1", "s2", "s3", "s4"]
HIPS = ["servo", "spring"]
# the observation is unbounded (disturbances can push θ̇ anywhere): the
# checker's only two complaints, about the infinite bounds, are expected
UNBOUNDED = ("minimum value is -infinity", "maximum value is infinity")


@pytest.mark.parametrize("hip", HIPS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_passes_gymnasiums_checker(hip, variant):
    env_id = {"servo": "BipedServo-v0", "spring": "BipedSpring-v0"}[hip]
    env = gym.make(env_id, variant=variant, render_mode="rgb_array", velocity_noise=0.02).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    other = [str(w.message) for w in caught if not any(u in str(w.message) for u in UNBOUNDED)]
    assert other == []
    assert env.observation_space.shape == (3 if variant in ("s3", "s4") else 2,)
    assert env.action_space.shape == (3 if variant in ("s2", "s3") else 2,)


def test_both_ids_are_registered_on_import_with_their_hip():
    assert set(biped_a3c.ENV_IDS) <= set(gym.registry)
    servo = gym.make("BipedServo-v0").unwrapped
    spring = gym.make("BipedSpring-v0").unwrapped
    assert (servo.hip, spring.hip) == ("servo", "spring")
    # the same action walks a different step on the two robots
    a = np.zeros(2)
    steps = []
    for env in (servo, spring):
        env.reset(seed=0, options={"theta_dot0": 1.3})
        steps.append(env.step(a)[4].get("step_time"))
    assert steps[0] is not None and steps[0] != steps[1]


def rollout(env, seed, n, actions_seed):
    rng = np.random.default_rng(actions_seed)
    obs, info = env.reset(seed=seed)
    out = [(obs.tolist(), sorted(info.items()))]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        out.append((obs.tolist(), r, term, trunc, sorted(info.items())))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs.tolist(), sorted(info.items())))
    return out


@pytest.mark.parametrize("hip", HIPS)
def test_reset_with_a_seed_is_deterministic_and_the_seed_matters(hip):
    def make():
        return BipedEnv(hip=hip, variant="s3", velocity_noise=0.05, push_noise=0.1, max_steps=30)

    a = rollout(make(), 11, 200, 5)
    b = rollout(make(), 11, 200, 5)
    assert a == b
    # one environment reseeded gives the same again
    env = make()
    rollout(env, 3, 50, 1)
    assert rollout(env, 11, 200, 5) == a
    # another seed: another θ̇₀ and other disturbances
    assert rollout(make(), 12, 200, 5) != a


def test_disturbances_change_the_walk():
    u = np.array([0.0, 1.0])
    walks = []
    for noise in (0.0, 0.05):
        env = BipedEnv(velocity_noise=noise, max_steps=20)
        env.reset(seed=4, options={"theta_dot0": 1.25})
        walks.append([env.step(u)[4].get("theta_dot_plus") for _ in range(5)])
    assert walks[0] != walks[1]


def first_steps(u=(0.0, 1.0), **kwargs):
    env = BipedEnv(max_steps=20, **kwargs)
    env.reset(seed=4, options={"theta_dot0": 1.25})
    infos = [env.step(np.array(u))[4] for _ in range(5)]
    return [(i.get("step_time"), i.get("hip_work")) for i in infos]


def test_every_walker_key_can_be_set_and_the_named_ones_either_way():
    # hip_accel (60 by default) moves the servo's swing, so its work
    assert first_steps(walker={"hip_accel": 120.0}) != first_steps()
    assert first_steps(walker={"hip_accel": 60.0}) == first_steps()
    assert first_steps(walker={"leg_length": 0.9}) != first_steps()
    # hip as an argument or as a [walker] key: the same robot
    spring = {"u": (0.5, 1.0, -0.75), "variant": "s2"}
    assert first_steps(walker={"hip": "spring"}, **spring) == first_steps(hip="spring", **spring)
    assert first_steps(walker={"velocity_noise": 0.05}) == first_steps(velocity_noise=0.05)


def simulate(biped_bin, info, hip, steps):
    args = [str(biped_bin), "simulate", "--hip", hip, "--json", "--steps", str(steps)]
    args += ["--vp", repr(info["vp"]), "--vk", repr(info["vk"]), "--sa", repr(info["sa"])]
    args += ["--theta-dot0", "1.25"]
    out = subprocess.run(args, check=True, capture_output=True, text=True).stdout
    return [json.loads(line) for line in out.splitlines()]


@pytest.mark.parametrize(
    "hip,variant,u",
    [
        ("servo", "s4", [0.0, 1.0]),  # walks
        ("servo", "s1", [-0.25, 0.5]),  # walks
        ("spring", "s2", [0.5, 1.0, -0.75]),  # walks
        ("servo", "s4", [-1.0, -0.5]),  # falls
        ("spring", "s2", [0.0, 0.0, 0.0]),  # falls
    ],
)
def test_a_constant_action_walks_as_biped_simulate_does(biped_bin, hip, variant, u):
    steps = 60
    env = BipedEnv(hip=hip, variant=variant, max_steps=steps)
    env.reset(seed=0, options={"theta_dot0": 1.25})
    ours = []
    for _ in range(steps):
        _, r, term, trunc, info = env.step(np.array(u))
        ours.append((r, term, trunc, info))
        if term or trunc:
            break
    theirs = simulate(biped_bin, ours[0][3], hip, steps)
    assert len(theirs) == len(ours)
    for k, ((r, term, trunc, info), line) in enumerate(zip(ours, theirs), start=1):
        assert line["step"] == k
        if "fell" in line:
            assert (r, term, info["fell"]) == (0.0, True, line["fell"])
            continue
        assert (r, term) == (1.0, False)
        assert trunc == (k == steps)
        for ours_key, their_key in [
            ("step_time", "step_time_s"),
            ("theta_minus", "theta_impact_rad"),
            ("theta_dot_plus", "thetadot_plus"),
            ("hip_work", "hip_work_j"),
            ("peak_torque", "peak_torque_nm"),
        ]:
            assert abs(info[ours_key] - line[their_key]) <= 1e-12, (k, ours_key)


def test_reward_termination_and_truncation():
    env = BipedEnv(max_steps=5)
    env.reset(seed=0, options={"theta_dot0": 1.25})
    results = [env.step(np.array([0.0, 1.0]))[1:4] for _ in range(5)]
    assert results == [(1.0, False, False)] * 4 + [(1.0, False, True)]
    env.reset(seed=0, options={"theta_dot0": 1.25})
    _, r, term, trunc, info = env.step(np.array([-1.0, -1.0]))
    assert (r, term, trunc) == (0.0, True, False) and "fell" in info


def test_actions_outside_the_box_are_clipped_as_the_learner_clips_them():
    env = BipedEnv(variant="s2")
    outs = []
    for u in ([1.0, -1.0, 1.0], [7.0, -3.0, 1e9]):
        env.reset(seed=2)
        outs.append(env.step(np.array(u)))
    assert outs[0][0].tolist() == outs[1][0].tolist()
    assert outs[0][4] == outs[1][4]


@pytest.mark.parametrize(
    "action,message",
    [
        ([np.nan, 0.0], "action[0] is NaN"),
        ([0.0, np.inf], "action[1] is inf"),
        ([0.0, 0.0, 0.0], "shape (2,)"),
        ([[0.0, 0.0]], "shape (2,)"),
        (0.5, "shape (2,)"),
        (["fast", "slow"], "must be numbers"),
        (None, "shape (2,)"),
    ],
)
def test_bad_actions_are_refused_with_a_clear_error(action, message):
    env = BipedEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError) as e:
        env.step(action)
    assert message in str(e.value)
    # the refused action moved nothing: the episode goes on
    _, r, *_ = env.step(np.array([0.0, 1.0]))
    assert r == 1.0


def test_stepping_outside_an_episode_is_an_error():
    env = BipedEnv()
    with pytest.raises(ValueError, match="call reset"):
        env.step(np.zeros(2))
    env.reset(seed=0, options={"theta_dot0": 1.25})
    env.step(np.array([-1.0, -1.0]))  # falls
    with pytest.raises(ValueError, match="call reset"):
        env.step(np.zeros(2))


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"hip": "knee"}, "hip must be"),
        ({"variant": "s5"}, "variant must be"),
        ({"max_steps": 0}, "max_steps"),
        ({"velocity_noise": -1.0}, "velocity_noise"),
        ({"push_noise": float("nan")}, "push_noise"),
        ({"reset_theta_dot": (2.0, 1.0)}, "reset_theta_dot"),
        ({"render_mode": "human"}, "render_mode"),
        ({"max_steps": "many"}, "max_steps must be int"),
        ({"reset_theta_dot": 1.3}, r"reset_theta_dot must be \(lo, hi\)"),
        ({"walker": {"hip_acel": 150.0}}, "hip_acel"),
        ({"walker": {"hip_accel": -1.0}}, "hip_accel"),
        ({"walker": {"vk": {"lo": 0.0}}}, "vk"),
        ({"walker": {"hip": "spring"}, "hip": "servo"}, "hip is given twice"),
        ({"walker": [1.0]}, "walker must be a dict"),
    ],
)
def test_bad_options_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        BipedEnv(**kwargs)


def test_bad_reset_options_are_refused_by_name():
    env = BipedEnv()
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"theta": 1.0})
    with pytest.raises(ValueError, match="theta_dot0"):
        env.reset(options={"theta_dot0": "fast"})
    with pytest.raises(ValueError, match="theta_dot0"):
        env.reset(options={"theta_dot0": float("inf")})


def test_rgb_array_frames_draw_the_robot():
    env = BipedEnv(render_mode="rgb_array", width=200, height=120)
    env.reset(seed=0, options={"theta_dot0": 1.25})
    frame = env.render()
    assert frame.shape == (120, 200, 3) and frame.dtype == np.uint8
    blue = np.all(frame == (31, 119, 180), axis=-1)
    orange = np.all(frame == (255, 127, 14), axis=-1)
    assert blue.sum() > 50 and orange.sum() > 50
    # the blue leg is the stance leg, in front (right) of the swing leg
    assert np.nonzero(blue)[1].mean() > np.nonzero(orange)[1].mean()
    # after a step the legs have swapped roles and keep their colours
    env.step(np.array([0.0, 1.0]))
    after = env.render()
    blue = np.all(after == (31, 119, 180), axis=-1)
    orange = np.all(after == (255, 127, 14), axis=-1)
    assert np.nonzero(blue)[1].mean() < np.nonzero(orange)[1].mean()
    env.reset(seed=0, options={"theta_dot0": 1.25})
    env.step(np.array([-1.0, -1.0]))  # a fall turns the robot red
    red = np.all(env.render() == (200, 30, 30), axis=-1)
    assert red.sum() > 100
    assert BipedEnv().render() is None

"""BipedVectorEnv: the same walks as N single environments, in one call."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from biped_a3c import BipedEnv, BipedVectorEnv

KW = dict(hip="servo", variant="s3", max_steps=12, velocity_noise=0.05, push_noise=0.1)


def test_equals_n_single_envs_with_next_step_autoreset():
    n, seed, steps = 5, 21, 300
    vec = BipedVectorEnv(num_envs=n, **KW)
    singles = [BipedEnv(**KW) for _ in range(n)]
    obs_v, _ = vec.reset(seed=seed)
    obs_s = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs_v, obs_s)
    rng = np.random.default_rng(0)
    done = np.zeros(n, bool)
    ends = 0
    for _ in range(steps):
        a = rng.uniform(-1, 1, vec.action_space.shape)
        obs_v, r_v, term_v, trunc_v, _ = vec.step(a)
        for i, e in enumerate(singles):
            if done[i]:
                o, _ = e.reset()
                r, term, trunc = 0.0, False, False
            else:
                o, r, term, trunc, _ = e.step(a[i])
            np.testing.assert_array_equal(obs_v[i], o)
            assert (r_v[i], term_v[i], trunc_v[i]) == (r, term, trunc)
        done = term_v | trunc_v
        ends += int(done.sum())
    assert ends > 20  # falls and truncations both happened and were reset
    assert vec.observation_space.shape == (n, 3) and vec.action_space.shape == (n, 3)


def test_make_vec_uses_the_rust_vector_env():
    vec = gym.make_vec("BipedSpring-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(vec.unwrapped, BipedVectorEnv)
    obs, _ = vec.reset(seed=1)
    assert obs.shape == (3, 3)
    obs, r, *_ = vec.step(np.zeros((3, 2)))
    assert r.shape == (3,)


def test_bad_actions_are_refused_before_any_walker_moves():
    vec = BipedVectorEnv(num_envs=3)
    obs0, _ = vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        vec.step(np.zeros((2, 2)))
    bad = np.zeros((3, 2))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"walker 2: action\[1\] is NaN"):
        vec.step(bad)
    # nothing moved: stepping now is the first step
    ref = BipedVectorEnv(num_envs=3)
    ref.reset(seed=0)
    np.testing.assert_array_equal(vec.step(np.zeros((3, 2)))[0], ref.step(np.zeros((3, 2)))[0])


def test_frames_of_every_walker():
    vec = BipedVectorEnv(num_envs=2, render_mode="rgb_array", width=64, height=48)
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and frames[0].shape == (48, 64, 3)

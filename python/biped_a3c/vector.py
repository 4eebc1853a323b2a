"""``BipedVectorEnv``: N walkers stepped in Rust in one call.

A Gymnasium ``VectorEnv`` with next-step autoreset (Gymnasium's default):
the step after a walker's episode ended resets it (its action is ignored;
reward 0, neither terminated nor truncated). Seeded with ``seed``, walker
``i`` is the single ``BipedEnv`` reset with ``seed + i``, and its autoresets
are that environment's ``reset()`` calls without a seed, step for step.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from biped_a3c import _native
from biped_a3c._checks import (
    as_actions,
    check_render_mode,
    native_args,
    theta_dot0_of,
    walker_seed,
)


class BipedVectorEnv(VectorEnv):
    """``num_envs`` walkers; the other arguments are ``BipedEnv``'s."""

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 2,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 8,
        hip: str | None = None,
        variant: str = "s4",
        max_steps: int = 150,
        velocity_noise: float | None = None,
        push_noise: float | None = None,
        reset_theta_dot: tuple[float, float] = (1.25, 1.5),
        render_mode: str | None = None,
        width: int = 480,
        height: int = 320,
        walker: dict | None = None,
    ):
        check_render_mode(render_mode, self.metadata["render_modes"])
        args = native_args(
            hip, variant, max_steps, velocity_noise, push_noise, reset_theta_dot, walker
        )
        self._sim = _native.VecWalker(int(num_envs), *args)
        probe = _native.Walker(*args[:2])
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.single_observation_space = spaces.Box(
            -np.inf, np.inf, shape=(probe.obs_dim,), dtype=np.float64
        )
        self.single_action_space = spaces.Box(
            -1.0, 1.0, shape=(probe.act_dim,), dtype=np.float64
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._seeded = False

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        super().reset(seed=seed if isinstance(seed, int) else None)
        theta_dot0 = theta_dot0_of(options)
        if seed is None and not self._seeded:
            seed = int(self.np_random.integers(0, 2**31))
        if seed is not None:
            seeds = (
                [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            )
            if len(seeds) != self.num_envs:
                raise ValueError(f"{len(seeds)} seeds for {self.num_envs} walkers")
            self._sim.seed([walker_seed(seeding.np_random(int(s))[0]) for s in seeds])
            self._seeded = True
        return self._sim.reset(theta_dot0), {}

    def step(self, actions):
        a = as_actions(actions, self.action_space.shape)
        obs, rewards, terminated, truncated = self._sim.step(a)
        return obs, rewards, terminated, truncated, {}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return tuple(
            np.frombuffer(self._sim.render(i, self.width, self.height), dtype=np.uint8)
            .reshape(self.height, self.width, 3)
            .copy()
            for i in range(self.num_envs)
        )

"""``BipedEnv``: one walker as a Gymnasium environment.

One environment step is one walking step of the paper's robot: the action,
held for the whole step, is chosen at a step start (both feet down), and the
step ends at the next heel strike or in a fall. The observation and the
action map are the learner's own (``walker::mdp`` in the Rust workspace):

* observation (float64): ``(θ − c)/s`` and ``(θ̇ − c)/s`` at the step
  start, plus the previous step time ``T_s`` for variants s3 and s4
  (centres and scales: the learner's defaults, θ −0.2/0.1 rad,
  θ̇ 1.0/0.5 rad/s, T_s 0.7/0.2 s; ``T_s`` is 0.7 s at an episode start);
* action (float64, each in [−1, 1], clipped like the learner's samples):
  ``V_p`` onto [0, 0.6] m/s, ``V_k`` onto [0, 7] rad/s, and for s2 and s3
  ``Sa`` onto [π/12, π/3] rad (servo) or [0, π/3] (spring); without ``Sa``
  the servo strikes at α = π/6 and the spring rests at 0;
* reward: 1 for each completed step, 0 for the step that falls;
* terminated at a fall, truncated after ``max_steps`` steps (150, the
  learner's target reward).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from biped_a3c import _native
from biped_a3c._checks import (
    as_actions,
    check_render_mode,
    native_args,
    theta_dot0_of,
    walker_seed,
)


class BipedEnv(gym.Env):
    """The paper's biped. Arguments:

    hip: ``"servo"`` (the paper's robot, a position-servo hip with a fixed
        strike angle) or ``"spring"`` (its equations 1–4).
    variant: the paper's Table 2, ``"s1"`` (θ, θ̇) → (V_p, V_k),
        ``"s2"`` (θ, θ̇) → (V_p, V_k, Sa), ``"s3"`` (θ, θ̇, T_s) →
        (V_p, V_k, Sa), ``"s4"`` (θ, θ̇, T_s) → (V_p, V_k) (the default).
    max_steps: the step limit (truncation).
    velocity_noise: std-dev (rad/s) of a normal deviate added to θ̇ at
        each impact (a disturbance; 0: none).
    push_noise: relative std-dev of a normal deviate on the knee's push
        at each impact (0: none).
    reset_theta_dot: resets draw θ̇₀ uniformly from this (lo, hi), rad/s,
        as the learner's training resets do; ``reset(options={"theta_dot0":
        x})`` starts from ``x`` instead.
    render_mode: ``None`` or ``"rgb_array"`` (a drawn frame of the robot
        at the current step start, ``height × width × 3`` uint8).
    walker: any ``[walker]`` keys of a run's config, as a dict with the
        config's names and types (``{"hip_accel": 150.0}``, ``{"vk":
        {"lo": 0.0, "hi": 1.5}}``); an unknown key or a bad value raises
        ``ValueError`` naming it. ``hip``, ``velocity_noise`` and
        ``push_noise`` may be given here or as arguments, not both.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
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
        self._sim = _native.Walker(*args)
        self.hip, self.variant = args[0], variant
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.observation_space = spaces.Box(
            -np.inf, np.inf, shape=(self._sim.obs_dim,), dtype=np.float64
        )
        self.action_space = spaces.Box(
            -1.0, 1.0, shape=(self._sim.act_dim,), dtype=np.float64
        )
        self._seeded = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        theta_dot0 = theta_dot0_of(options)
        if seed is not None or not self._seeded:
            self._sim.seed(walker_seed(self.np_random))
            self._seeded = True
        obs = self._sim.reset(theta_dot0)
        return obs, self._sim.info()

    def step(self, action):
        a = as_actions(action, self.action_space.shape)
        return self._sim.step(a)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        frame = self._sim.render(self.width, self.height)
        return np.frombuffer(frame, dtype=np.uint8).reshape(self.height, self.width, 3).copy()

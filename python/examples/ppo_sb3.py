"""Stable-Baselines3 PPO on BipedServo-v0 (needs `pip install
stable-baselines3`, which brings torch; not run in CI).

Trains on 8 walkers, logs to TensorBoard under runs/sb3 (beside this
project's own runs), then walks the deterministic policy for up to 5,500
steps, the paper's test.
"""

import gymnasium as gym
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import biped_a3c  # noqa: F401  (registers the environments)

env = make_vec_env("BipedServo-v0", n_envs=8, seed=0, env_kwargs={"variant": "s4"})
model = PPO("MlpPolicy", env, n_steps=256, batch_size=256, gamma=0.99, verbose=1,
            tensorboard_log="runs/sb3")
model.learn(total_timesteps=200_000)
model.save("runs/sb3/ppo_biped_servo")

test = gym.make("BipedServo-v0", variant="s4", max_steps=5500)
obs, _ = test.reset(seed=1, options={"theta_dot0": 1.25})
steps = 0
while True:
    action, _ = model.predict(obs, deterministic=True)
    obs, reward, terminated, truncated, _ = test.step(action)
    steps += int(reward)
    if terminated or truncated:
        break
print(f"the deterministic policy walks {steps} steps")

"""A random agent on BipedServo-v0: one episode, its reward and how it ended."""

import gymnasium as gym

import biped_a3c  # noqa: F401  (registers BipedServo-v0 and BipedSpring-v0)

env = gym.make("BipedServo-v0", variant="s4", render_mode="rgb_array")
obs, info = env.reset(seed=0)
total = 0.0
while True:
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    total += reward
    if terminated or truncated:
        break
frame = env.render()  # the robot at its last step start, (320, 480, 3) uint8
print(f"reward {total:.0f}, ended by {info.get('fell', 'the step limit')}, frame {frame.shape}")

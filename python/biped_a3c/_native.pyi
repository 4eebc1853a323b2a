"""Type stubs of the Rust extension (python/src/lib.rs)."""

import numpy as np
import numpy.typing as npt

class Walker:
    def __init__(
        self,
        hip: str = "servo",
        variant: str = "s4",
        max_steps: int = 150,
        velocity_noise: float = 0.0,
        push_noise: float = 0.0,
        reset_theta_dot: tuple[float, float] = (1.25, 1.5),
    ) -> None: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def act_dim(self) -> int: ...
    def seed(self, seed: int) -> None: ...
    def reset(self, theta_dot0: float | None = None) -> npt.NDArray[np.float64]: ...
    def step(
        self, action: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], float, bool, bool, dict[str, float | int | str]]: ...
    def info(self) -> dict[str, float | int | str]: ...
    def render(self, width: int = 480, height: int = 320) -> bytes: ...

class VecWalker:
    def __init__(
        self,
        num_envs: int,
        hip: str = "servo",
        variant: str = "s4",
        max_steps: int = 150,
        velocity_noise: float = 0.0,
        push_noise: float = 0.0,
        reset_theta_dot: tuple[float, float] = (1.25, 1.5),
    ) -> None: ...
    @property
    def num_envs(self) -> int: ...
    def seed(self, seeds: list[int]) -> None: ...
    def reset(self, theta_dot0: float | None = None) -> npt.NDArray[np.float64]: ...
    def step(
        self, actions: npt.NDArray[np.float64]
    ) -> tuple[
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
    ]: ...
    def info(self, i: int) -> dict[str, float | int | str]: ...
    def render(self, i: int, width: int = 480, height: int = 320) -> bytes: ...

"""Gymnasium environment and natively vectorized SB3 VecEnv for the waypoint task (spec §7).

- Observation: [x (18: p, R row-major, v, ω), p_ref (3)] as float32 (the float64 state is in
  ``info["state"]``).
- Action: a ∈ [−1, 1]³, velocity command v_cmd = command_limit · a (2 m/s per axis, the
  spec's clamp range; the scale is a power of two, so v_cmd is exact).
- Episode: 400 steps at 200 Hz from hover at (0, 0, 0.1); the waypoint is drawn uniformly from
  the spec's box at reset, or given as ``options={"waypoint": (x, y, z)}``.
- Reward: r_t = −|p_t − p_ref|² for the state before step t, plus −1000|p_N − p_ref|² on the
  last step, so that −Σ r_t = J (spec §7). The fixed horizon ends the episode with
  ``terminated=True`` (or ``truncated=True`` with ``end_signal="truncated"``).
- Dynamics: f_R (mass ×1.2, inertia ×0.8) by default ("ideal"); ``randomize=True`` draws the
  mass and inertia scale factors independently from U(0.7, 1.3) at every reset ("robust"; one
  factor scales all of diag(J)).
"""
from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding

from ._core import BatchSimulator, Simulator

REAL_MASS_SCALE, REAL_INERTIA_SCALE = 1.2, 0.8
RANDOMIZATION_RANGE = (0.7, 1.3)


class _EpisodeSampler:
    """Waypoint and dynamics of one episode from an env's RNG (the same order everywhere, so a
    vectorized env i seeded with s + i repeats the single env seeded with s + i)."""

    def __init__(self, box: np.ndarray, randomize: bool, mass_scale: float, inertia_scale: float):
        self.low, self.high = np.asarray(box[0]), np.asarray(box[1])
        self.randomize, self.mass_scale, self.inertia_scale = randomize, mass_scale, inertia_scale

    def sample(self, rng: np.random.Generator, options: dict | None):
        waypoint = rng.uniform(self.low, self.high)
        if self.randomize:
            mass, inertia = rng.uniform(*RANDOMIZATION_RANGE, size=2)
        else:
            mass, inertia = self.mass_scale, self.inertia_scale
        if options and options.get("waypoint") is not None:
            waypoint = np.asarray(options["waypoint"], dtype=np.float64).reshape(3)
        return waypoint, float(mass), float(inertia)


def _observation_space() -> gym.spaces.Box:
    return gym.spaces.Box(-np.inf, np.inf, shape=(21,), dtype=np.float32)


def _action_space() -> gym.spaces.Box:
    return gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


class QuadWaypointEnv(gym.Env):
    """Single quadcopter waypoint episode on hygipo's C++ simulator (``hygipo/QuadWaypoint-v0``)."""

    metadata = {"render_modes": []}

    def __init__(self, randomize: bool = False, mass_scale: float = REAL_MASS_SCALE,
                 inertia_scale: float = REAL_INERTIA_SCALE, end_signal: str = "terminated",
                 config: str = "", render_mode: str | None = None):
        if end_signal not in ("terminated", "truncated"):
            raise ValueError("end_signal must be 'terminated' or 'truncated'")
        if render_mode is not None:
            raise ValueError("QuadWaypointEnv has no render modes")
        self.render_mode = None
        self._sim = BatchSimulator(1, config)
        info = Simulator(1.0, 1.0, config)
        self.command_limit = info.command_limit
        self._sampler = _EpisodeSampler(info.waypoint_box, randomize, mass_scale, inertia_scale)
        self.end_signal = end_signal
        self.observation_space = _observation_space()
        self.action_space = _action_space()
        self._episode: dict[str, Any] = {}
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        waypoint, mass, inertia = self._sampler.sample(self.np_random, options)
        self._sim.reset(0, waypoint, mass, inertia)
        self._episode = {"waypoint": waypoint, "mass_scale": mass, "inertia_scale": inertia}
        self._needs_reset = False
        return self._obs(), self._info()

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (the episode has ended)")
        a = np.asarray(action, dtype=np.float64).reshape(1, 3)
        rewards, done = self._sim.step(self.command_limit * a)
        end = bool(done[0])
        self._needs_reset = end
        terminated = end and self.end_signal == "terminated"
        truncated = end and self.end_signal == "truncated"
        return self._obs(), float(rewards[0]), terminated, truncated, self._info()

    def _obs(self) -> np.ndarray:
        return self._sim.observations()[0].astype(np.float32)

    def _info(self) -> dict[str, Any]:
        return {"state": self._sim.states()[0].copy(), "t": self._sim.steps()[0], **self._episode}


try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError:  # SB3 is optional for the core package
    VecEnv = object  # type: ignore[misc,assignment]


class QuadWaypointVecEnv(VecEnv):  # type: ignore[misc]
    """n quadcopter episodes stepped by one C++ call (SB3 VecEnv, same-step autoreset).

    Env i draws its episodes from its own RNG seeded with seed + i, exactly as a
    ``QuadWaypointEnv`` reset with seed + i and then without a seed."""

    def __init__(self, num_envs: int, randomize: bool = False,
                 mass_scale: float = REAL_MASS_SCALE, inertia_scale: float = REAL_INERTIA_SCALE,
                 end_signal: str = "terminated", config: str = "", seed: int | None = None):
        if end_signal not in ("terminated", "truncated"):
            raise ValueError("end_signal must be 'terminated' or 'truncated'")
        self._sim = BatchSimulator(num_envs, config)
        info = Simulator(1.0, 1.0, config)
        self.command_limit = info.command_limit
        self._sampler = _EpisodeSampler(info.waypoint_box, randomize, mass_scale, inertia_scale)
        self.end_signal = end_signal
        self._rngs = [seeding.np_random(None if seed is None else seed + i)[0] for i in range(num_envs)]
        self._episodes: list[dict[str, Any]] = [{} for _ in range(num_envs)]
        self._actions = np.zeros((num_envs, 3))
        self._next_seed: int | None = None
        self._options: list[dict] = [{} for _ in range(num_envs)]
        self.render_mode = None
        super().__init__(num_envs, _observation_space(), _action_space())

    # -- VecEnv interface --------------------------------------------------------------------
    def reset(self):
        if self._next_seed is not None:
            self._rngs = [seeding.np_random(self._next_seed + i)[0] for i in range(self.num_envs)]
            self._next_seed = None
        for i in range(self.num_envs):
            self._reset_env(i, self._options[i])
        self._options = [{} for _ in range(self.num_envs)]
        self.reset_infos = [self._info(i) for i in range(self.num_envs)]
        return self._sim.observations().astype(np.float32)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 3)

    def step_wait(self):
        rewards, done = self._sim.step(self.command_limit * self._actions)
        obs = self._sim.observations().astype(np.float32)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        dones = np.asarray(done, dtype=bool)
        for i in np.flatnonzero(dones):
            infos[i] = self._info(i)
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = self.end_signal == "truncated"
            self._reset_env(i, None)
            obs[i] = self._sim.observations()[i].astype(np.float32)
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def close(self) -> None:
        pass

    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        self._next_seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def set_options(self, options=None) -> None:
        if options is None:
            options = {}
        self._options = list(options) if isinstance(options, list) else [dict(options)] * self.num_envs

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._indices(indices)]

    # -- helpers -----------------------------------------------------------------------------
    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices

    def _reset_env(self, i: int, options: dict | None) -> None:
        waypoint, mass, inertia = self._sampler.sample(self._rngs[i], options)
        self._sim.reset(i, waypoint, mass, inertia)
        self._episodes[i] = {"waypoint": waypoint, "mass_scale": mass, "inertia_scale": inertia}

    def _info(self, i: int) -> dict[str, Any]:
        return {"state": self._sim.states()[i].copy(), "t": self._sim.steps()[i], **self._episodes[i]}

    def states(self) -> np.ndarray:
        """float64 states of all envs (n × 18)."""
        return self._sim.states().copy()

"""Gymnasium env over :class:`World`: the fast, DDS-free path for training and evaluation.

Observations are built from the same :class:`~arl_planner.contract.frame.Frame` the bridge node
publishes, by the same :func:`~arl_planner.contract.observation.build_observation`, so a policy
trained here sees identical inputs on ROS. Registered as ``ArlDriving-v0``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import gymnasium as gym
import numpy as np

from arl_planner.contract.command import check_command
from arl_planner.contract.frame import Frame
from arl_planner.contract.observation import ObservationLayout, build_observation, default_layout
from arl_sim_bridge.scenario import ScenarioConfig, load_scenario
from arl_sim_bridge.world import StepResult, World

if TYPE_CHECKING:
    from arl_sim_bridge.render import TopDownRenderer

# Training maps come from [0, TRAIN_SEEDS); evaluation uses seeds from EVAL_SEED_START on,
# which training never sees (MetaDrive's held-out generalisation protocol).
TRAIN_SEEDS = 1000
EVAL_SEED_START = 100_000


def validate_action(action: Any) -> np.ndarray:
    """Return ``action`` as a float array ``[steering, throttle]``, refusing bad values.

    Raises:
        ValueError: Naming the value when it is not two finite numbers in [-1, 1].
    """
    check = check_command(action, noun="action", tolerance=1e-6)
    if check.problem is not None:
        raise ValueError(check.problem)
    assert check.command is not None  # check_command always gives a command without a problem
    return check.command


class ArlDrivingEnv(gym.Env):
    """A paper scenario as a gymnasium env: 59 observations in [0, 1], 2 actions in [-1, 1].

    Args:
        scenario: A scenario name (``s1`` .. ``s5``), a YAML path or a loaded config.
        map_seeds: Map seeds to draw episodes from; default: the training range.
        render_mode: ``"rgb_array"`` for top-down frames, or None.
        overrides: Nested overrides applied to the scenario (e.g. the lateral reward).
    """

    # gymnasium's Env annotates its class-level metadata as an instance variable.
    metadata: ClassVar[dict[str, Any]] = {  # type: ignore[misc]
        "render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: str | ScenarioConfig = "s1", *,
                 map_seeds: range | list[int] | None = None, render_mode: str | None = None,
                 overrides: dict | None = None) -> None:
        super().__init__()
        if isinstance(scenario, ScenarioConfig):
            if overrides:
                raise ValueError("overrides apply to scenario names or paths, not to a config")
            self.scenario = scenario
        else:
            self.scenario = load_scenario(scenario, overrides)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r} is not supported, expected None or "
                             "'rgb_array'")
        self.render_mode = render_mode
        self.map_seeds = list(map_seeds if map_seeds is not None else range(TRAIN_SEEDS))
        if not self.map_seeds:
            raise ValueError("map_seeds is empty, expected at least one seed")
        self.layout: ObservationLayout = default_layout()
        if self.layout.lidar_beams != self.scenario.sensors.lidar_beams:
            raise ValueError(f"scenario lidar_beams {self.scenario.sensors.lidar_beams} differs "
                             f"from the observation layout's {self.layout.lidar_beams}")
        self.observation_space = gym.spaces.Box(0.0, 1.0, (self.layout.size,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.world: World | None = None
        self._frame: Frame | None = None
        self._renderer: TopDownRenderer | None = None
        self._episode_reward = 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict]:
        """Start an episode; ``options={"map_seed": n}`` picks the map, else one is drawn."""
        super().reset(seed=seed)
        options = options or {}
        map_seed = options.get("map_seed")
        if map_seed is None:
            map_seed = int(self.map_seeds[self.np_random.integers(len(self.map_seeds))])
        self.world = World(self.scenario, int(map_seed), self.np_random)
        self._episode_reward = 0.0
        if self._renderer is not None:
            self._renderer.set_world(self.world)
        frame = self._frame = self.world.frame()
        return build_observation(frame, self.layout), self._info(frame, None)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``[steering, throttle]`` for one 0.1 s control step."""
        if self.world is None:
            raise RuntimeError("step() called before reset()")
        if self.world.outcome is not None:
            raise RuntimeError(f"step() called after the episode ended ({self.world.outcome}); "
                               "call reset()")
        result = self.world.step(validate_action(action))
        self._episode_reward += result.reward.total
        frame = self._frame = self.world.frame()
        return (build_observation(frame, self.layout), result.reward.total, result.terminated,
                result.truncated, self._info(frame, result))

    def last_frame(self) -> Frame:
        """The message contents of the current step (what the bridge would publish).

        It is the frame the last observation was built from, not built again.
        """
        if self.world is None:
            raise RuntimeError("last_frame() called before reset()")
        assert self._frame is not None  # reset() sets both
        return self._frame

    def _info(self, frame: Frame, result: StepResult | None) -> dict:
        world = self.world
        assert world is not None  # called by reset() and step(), once the world exists
        info = {"scenario": self.scenario.name, "map_seed": world.road.seed, "step": world.steps,
                "route_completion": world.route_completion(), "speed": frame.odom.speed,
                "episode_reward": self._episode_reward, "outcome": world.outcome}
        if result is not None:
            terms = result.reward
            info["reward_terms"] = {"progress": terms.progress, "driving": terms.driving,
                                    "speed": terms.speed, "smoothness": terms.smoothness,
                                    "terminal": terms.terminal,
                                    "lateral_factor": terms.lateral_factor}
        return info

    def render(self) -> np.ndarray | None:
        """A top-down RGB frame (H, W, 3) centred on the ego, with ``render_mode="rgb_array"``."""
        if self.render_mode != "rgb_array":
            return None
        if self.world is None:
            raise RuntimeError("render() called before reset()")
        if self._renderer is None:
            from arl_sim_bridge.render import TopDownRenderer

            self._renderer = TopDownRenderer()
            self._renderer.set_world(self.world)
        return self._renderer.render(self.world)

    def close(self) -> None:
        """Release the renderer."""
        self._renderer = None


class ScenarioMixture(gym.Env):
    """Several scenarios as one env: each episode draws its scenario uniformly, then its map as
    :class:`ArlDrivingEnv` does.

    The scenarios' envs share this env's ``np_random``, so one generator decides every episode
    (scenario, map, spawn lane, traffic): seeding the mixture, or restoring that generator's
    state, repeats its episodes exactly. Infos carry the episode's ``scenario``.

    Args:
        scenarios: Two or more distinct scenario names or YAML paths.
        map_seeds: Map seeds of every scenario; default: the training range.
        overrides: Nested overrides applied to every scenario.
    """

    # gymnasium's Env annotates its class-level metadata as an instance variable.
    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}  # type: ignore[misc]

    def __init__(self, scenarios: Sequence[str], *, map_seeds: range | list[int] | None = None,
                 overrides: dict | None = None) -> None:
        super().__init__()
        names = list(scenarios)
        if len(names) < 2 or len(set(names)) != len(names):
            raise ValueError(f"a scenario mixture needs two or more distinct scenarios, got "
                             f"{names}")
        self.envs = {name: ArlDrivingEnv(name, map_seeds=map_seeds, overrides=overrides)
                     for name in names}
        first = self.envs[names[0]]
        self.observation_space, self.action_space = first.observation_space, first.action_space
        self.current: ArlDrivingEnv | None = None
        """The env of the running episode."""

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict]:
        """Start an episode; ``options`` may pick its ``scenario`` and ``map_seed``."""
        super().reset(seed=seed)
        options = dict(options or {})
        names = list(self.envs)
        name = options.pop("scenario", None)
        if name is None:
            name = names[int(self.np_random.integers(len(names)))]
        elif name not in self.envs:
            raise ValueError(f"scenario {name!r} is not in this mixture, expected one of {names}")
        self.current = self.envs[name]
        self.current.np_random = self.np_random
        return self.current.reset(options=options)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Step the running episode's scenario."""
        if self.current is None:
            raise RuntimeError("step() called before reset()")
        return self.current.step(action)

    def last_frame(self) -> Frame:
        """The running episode's current frame (see :meth:`ArlDrivingEnv.last_frame`)."""
        if self.current is None:
            raise RuntimeError("last_frame() called before reset()")
        return self.current.last_frame()


def make_env(scenario: str | Sequence[str], *, map_seeds: range | list[int] | None = None,
             overrides: dict | None = None) -> ArlDrivingEnv | ScenarioMixture:
    """One scenario's env for a name or path, a :class:`ScenarioMixture` for a list of them."""
    if isinstance(scenario, str):
        return ArlDrivingEnv(scenario, map_seeds=map_seeds, overrides=overrides)
    return ScenarioMixture(scenario, map_seeds=map_seeds, overrides=overrides)

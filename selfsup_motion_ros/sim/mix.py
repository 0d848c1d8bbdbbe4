"""Scene mixes: one base ``SimConfig`` varied per scene seed, so a training set spans traffic densities, speed
mixes and ego behaviour (cruising, turning, stop-and-go) instead of one scene type repeated.

The variation is drawn from the seed alone: the same seed gives the same scene config, so a scene can be remade
(or checked) from its seed and the base config.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from selfsup_motion_ros.sim.config import SimConfig

_MIX_STREAM = 7  # seed-sequence key of the mix draws (the scene itself uses the plain seed)


@dataclass(frozen=True)
class SceneMix:
    """Ranges that each scene's config is drawn from, uniformly.

    Attributes:
        density: factor on the base world's actor counts (cars, trucks, cyclists, pedestrians) per scene.
        vru_share: factor on cyclists and pedestrians only, on top of ``density`` (slow-traffic scenes).
        ego_max_speed: the ego's top cruise speed [m/s]; its lowest cruise speed is a fraction of it.
        ego_stop_rate: ego stops per 10 s of driving (0 = never stops).
        ego_turn_probability: chance that the ego turns at an intersection.
    """

    density: tuple[float, float] = (0.4, 1.6)
    vru_share: tuple[float, float] = (0.5, 2.0)
    ego_max_speed: tuple[float, float] = (4.0, 16.0)
    ego_stop_rate: tuple[float, float] = (0.0, 1.5)
    ego_turn_probability: tuple[float, float] = (0.1, 0.9)

    def __post_init__(self) -> None:
        for name in ("density", "vru_share", "ego_max_speed", "ego_stop_rate", "ego_turn_probability"):
            lo, hi = getattr(self, name)
            if not (0 <= lo <= hi):
                raise ValueError(f"scene mix {name} must be (low, high) with 0 <= low <= high, got {(lo, hi)}")
        if self.ego_max_speed[0] <= 0 or self.ego_turn_probability[1] > 1:
            raise ValueError(f"scene mix: ego_max_speed must be > 0 and ego_turn_probability <= 1, got "
                             f"{self.ego_max_speed} and {self.ego_turn_probability}")


def mixed_scene_config(base: SimConfig, *, seed: int, mix: SceneMix) -> SimConfig:
    """The sim config of scene ``seed``: ``base`` with actor counts and ego behaviour drawn from ``mix``."""
    rng = np.random.default_rng([int(seed), _MIX_STREAM])
    density = rng.uniform(*mix.density)
    vru = density * rng.uniform(*mix.vru_share)
    world = dataclasses.replace(
        base.world, cars=round(base.world.cars * density), trucks=round(base.world.trucks * density),
        cyclists=round(base.world.cyclists * vru), pedestrians=round(base.world.pedestrians * vru))
    top = float(rng.uniform(*mix.ego_max_speed))
    ego = dataclasses.replace(base.ego, max_speed=top, cruise_min=top * float(rng.uniform(0.4, 0.9)),
                              stop_rate=float(rng.uniform(*mix.ego_stop_rate)),
                              turn_probability=float(rng.uniform(*mix.ego_turn_probability)))
    return dataclasses.replace(base, world=world, ego=ego)

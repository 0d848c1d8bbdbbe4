"""Object kinds of the world: material id, nuScenes-style category (empty for unannotated structure such as
buildings, as in nuScenes), instance-id prefix, LiDAR reflectivity and colour palette."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Kind:
    """One kind of object.

    Attributes:
        material: index into KINDS (also the camera texture and the LiDAR reflectivity).
        name: instance-id prefix.
        category: nuScenes category, or "" for structure that nuScenes does not annotate.
        reflectivity: mean LiDAR intensity at normal incidence, 0..255.
        palette: candidate RGB colours.
    """

    material: int
    name: str
    category: str
    reflectivity: float
    palette: tuple[tuple[int, int, int], ...]


_KIND_ROWS = (
    ("building", "", 40.0, ((196, 180, 150), (168, 92, 70), (150, 150, 150), (200, 190, 170), (120, 110, 100),
                            (176, 190, 200), (210, 200, 180))),
    ("wall", "", 30.0, ((160, 160, 155), (130, 120, 110), (180, 170, 150))),
    ("pole", "", 60.0, ((70, 72, 75), (90, 90, 90))),
    ("trunk", "", 20.0, ((92, 70, 50),)),
    ("foliage", "", 15.0, ((60, 110, 50), (80, 125, 60), (50, 95, 45))),
    ("car", "vehicle.car", 70.0, ((235, 235, 235), (30, 30, 32), (170, 172, 175), (110, 110, 115), (160, 30, 30),
                                  (40, 70, 150), (25, 40, 80), (50, 90, 60), (200, 190, 160))),
    ("truck", "vehicle.truck", 60.0, ((240, 240, 235), (220, 180, 40), (170, 40, 35), (50, 80, 140))),
    ("bus", "vehicle.bus.rigid", 60.0, ((210, 60, 40), (230, 230, 225), (40, 100, 170))),
    ("cyclist", "vehicle.bicycle", 35.0, ((200, 40, 40), (40, 40, 40), (40, 120, 200), (230, 200, 40))),
    ("pedestrian", "human.pedestrian.adult", 25.0, ((60, 60, 90), (140, 40, 40), (40, 90, 60), (200, 190, 170),
                                                     (30, 30, 30), (120, 80, 140), (90, 120, 170))),
    ("cone", "movable_object.trafficcone", 120.0, ((245, 110, 20),)),
    ("barrier", "movable_object.barrier", 90.0, ((225, 225, 220), (200, 60, 50))),
    ("rack", "static_object.bicycle_rack", 80.0, ((150, 155, 160),)),
    ("bin", "movable_object.pushable_pullable", 40.0, ((50, 100, 60), (80, 80, 85))),
    ("ego", "", 70.0, ((235, 235, 240),)),
)

KINDS: tuple[Kind, ...] = tuple(Kind(i, name, cat, refl, pal) for i, (name, cat, refl, pal) in enumerate(_KIND_ROWS))
KIND_BY_NAME: dict[str, Kind] = {k.name: k for k in KINDS}
REFLECTIVITY = np.array([k.reflectivity for k in KINDS], dtype=np.float32)

# Ground reflectivity by roads.ASPHALT, SIDEWALK, LAWN, WHITE_PAINT, YELLOW_PAINT.
GROUND_REFLECTIVITY = np.array([12.0, 25.0, 8.0, 110.0, 90.0], dtype=np.float32)

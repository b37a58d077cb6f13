"""Which vehicles CEI drives: a seeded draw per vehicle id at a share (:func:`chosen`), the one
definition the plugin, ``cei-sumo traffic --sumocfg`` and generated traffic runs use."""

from __future__ import annotations

import zlib

import numpy as np


def chosen(vehicle_id: str, share: float, seed: int) -> bool:
    """Whether a vehicle of the CEI vType is driven at this share: a seeded uniform draw per
    vehicle id, so the vehicles chosen at share 0.25 are among those chosen at 0.5 (same seed)."""
    if share >= 1.0:
        return True
    if share <= 0.0:
        return False
    return bool(np.random.default_rng([int(seed) % 2**32, zlib.crc32(vehicle_id.encode())]).random() < share)

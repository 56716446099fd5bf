"""A stand-in for the vision computer's output: where to cut each fish on the line.

Fish arrive one every ``pace_s`` on the conveyor. For each the camera finds the cut line (behind
the head, for a head cut) and the blade must be there before the fish reaches the cutter: the
x axis sets the cut position along the fish, the y axis the blade depth. Both scale with the
fish's size, which varies from fish to fish (a seeded generator, so a demo run is repeatable).
"""

from __future__ import annotations

import random
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Fish:
    index: int
    length_m: float
    target_id: str
    x_m: float   # cut position along the fish, in the x axis's frame
    y_m: float   # blade depth, in the y axis's frame

    def payload(self) -> dict:
        return {"id": self.target_id, "x_m": round(self.x_m, 6), "y_m": round(self.y_m, 6)}


def fish_line(count: int = 24, seed: int = 2026, mean_length_m: float = 0.55, spread_m: float = 0.08) -> list[Fish]:
    """``count`` fish: lengths around ``mean_length_m`` (salmon-sized); cut behind the head at 21 %
    of the length from the nose, the depth at 45 % of the body height (height ~ 0.22 x length)."""
    rng = random.Random(seed)
    out = []
    for k in range(count):
        length = min(max(rng.gauss(mean_length_m, spread_m), 0.35), 0.75)
        x = 0.04 + 0.21 * length + rng.uniform(-0.01, 0.01)   # conveyor registration error +-10 mm
        y = 0.06 + 0.45 * 0.22 * length * 2.0                 # blade travel to the spine
        out.append(Fish(k, length, f"fish-{k + 1:03d}", x, y))
    return out

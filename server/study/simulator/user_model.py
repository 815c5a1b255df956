"""How a simulated user's hand moves (docs/design.md §9).

Straight lines at a speed given by Fitts' law for a target of the prop's width, plus a fixed
pause for every reset prompt. The constants were calibrated once, so that the single-user task
with CC1 on scene U at T2 (50 moves, 30 seeds) lands near the paper's CC1 completion time
(its Table 5: 240.4 s), and are frozen: see ``docs/simulator.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class UserModel:
    fitts_a: float = 0.4248
    """Intercept (s): reaction, grasp or release, per aimed movement (calibrated)."""
    fitts_b: float = 0.25
    """Slope (s/bit), a typical value for aimed 3-D reaching movements in VR."""
    target_width: float = 0.10
    """W (m): the prop's side."""
    reset_pause: float = 1.0
    """Pause for each reset prompt (s): noticing it and touching the reset point."""
    placement_noise: float = 0.0
    """σ (m) of the real placement around the planned location, per axis."""
    pose_dropout: float = 0.0
    """Chance that the tracker loses the pose at a goal (the user's events still come): the
    session then goes on from the last pose it saw."""

    def movement_time(self, distance: float) -> float:
        """Fitts (Shannon form): MT = a + b·log2(D/W + 1)."""
        return self.fitts_a + self.fitts_b * math.log2(max(distance, 0.0) / self.target_width + 1.0)

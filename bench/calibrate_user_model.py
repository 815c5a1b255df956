"""Calibrate the simulated user's Fitts intercept once (docs/design.md §9), then freeze it in
server/study/simulator/user_model.py.

Completion time is linear in the intercept ``a`` (the number of aimed movements does not depend
on it), so one pass with a = 0 gives the ``a`` at which CC1 on scene U at T2 (50 moves, 30 seeds)
averages the paper's CC1 completion time (its Table 5: 240.4 s). The slope ``b`` and the reset
pause are fixed beforehand (see user_model.py).

    python bench/calibrate_user_model.py [--seeds 30] [--target 240.4]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

from pihr.server.engine import PRESETS
from pihr.server.study.simulator import RunConfig, UserModel, run_many
from pihr.server.study.simulator.runner import GeneratedScene


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--target", type=float, default=240.4)
    args = ap.parse_args()
    base = UserModel()
    factory = GeneratedScene("U", 50, PRESETS["T2"])
    seeds = range(args.seeds)
    zero = run_many(factory, [RunConfig("cc1", user_model=replace(base, fitts_a=0.0))], seeds, progress=False)
    one = run_many(factory, [RunConfig("cc1", user_model=replace(base, fitts_a=1.0))], seeds, progress=False)
    t0 = sum(r["completion_time_s"] for r in zero) / len(zero)
    t1 = sum(r["completion_time_s"] for r in one) / len(one)
    a = (args.target - t0) / (t1 - t0)
    now = run_many(factory, [RunConfig("cc1", user_model=base)], seeds, progress=False)
    t_now = sum(r["completion_time_s"] for r in now) / len(now)
    print(json.dumps({"fitts_b": base.fitts_b, "reset_pause": base.reset_pause, "target_s": args.target,
                      "movements_per_run": t1 - t0, "calibrated_fitts_a": round(a, 4),
                      "current_fitts_a": base.fitts_a, "cc1_time_with_current_s": round(t_now, 2)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

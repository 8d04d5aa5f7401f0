"""Per-task success of each arm over stored runs paired with their oracle re-runs.

    python per_task.py STORED_RUN:RERUN [STORED_RUN:RERUN ...]
"""

import runpy
import sys
from pathlib import Path

from sva_gym.evaluate import EvalResults

POOL = runpy.run_path(str(Path(__file__).resolve().parents[2] / "pool_runs.py"))

pooled = EvalResults()
for arg in sys.argv[1:]:
    pooled = pooled + POOL["load_run"](arg)[1]
arms = ["base", "sva", "preference", "oracle", "oracle-d6"]
print("| arm | " + " | ".join(pooled.tasks) + " | all |")
print("|---|" + "---:|" * (len(pooled.tasks) + 1))
for arm in arms:
    rates = [pooled.success_rate(arm, task=t) for t in pooled.tasks]
    print(f"| {arm} | " + " | ".join(f"{r:.2f}" for r in rates)
          + f" | **{pooled.success_rate(arm):.3f}** |")

"""Table of depth.jsonl: success per task and pooled, with 95% Wilson intervals.

    python summarize.py depth.jsonl > depth.txt
"""

import json
import sys

from sva_gym.metrics import wilson_interval

rows = [json.loads(line) for line in open(sys.argv[1])]
order = ["push-v3", "pick-place-v3", "peg-insert-side-v3", "assembly-v3"]
rows.sort(key=lambda r: order.index(r["task"]) if r["task"] in order else len(order))
arms = list(rows[0]["arms"])
print("| arm | " + " | ".join(r["task"] for r in rows) + " | pooled | 95% Wilson | episodes |"
      " seconds |")
print("|---|" + "---:|" * len(rows) + "---:|---|---:|---:|")
for arm in arms:
    ok = [sum(r["arms"][arm]["successes"]) for r in rows]
    n = [len(r["arms"][arm]["successes"]) for r in rows]
    lo, hi = wilson_interval(sum(ok), sum(n))
    secs = sum(r["arms"][arm]["seconds"] for r in rows)
    print(f"| {arm} | " + " | ".join(f"{k}/{m}" for k, m in zip(ok, n, strict=True))
          + f" | **{sum(ok) / sum(n):.3f}** | [{lo:.2f}, {hi:.2f}] | {sum(n)} | {secs:.0f} |")

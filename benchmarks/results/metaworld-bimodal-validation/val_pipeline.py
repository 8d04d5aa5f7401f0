"""Run the bench pipeline with *validation* seeds in the held-out role (never seeds 6-9).

    python val_pipeline.py OUT_DIR [task,task] [key=value ...]

seeds 0-5 are searched (as in the quick profile), seeds 500-503 play the held-out role,
the lambda sweep uses seeds 600-603. Overrides are Settings fields (Python literals), plus
profile=NAME (default quick-v3: the profile named "quick" when this script and its reports
were committed, 23522c5).
"""
import ast
import sys
import warnings

warnings.filterwarnings("ignore")
from sva_gym.bench import run_suite  # noqa: E402

if __name__ == "__main__":
    out = sys.argv[1]
    tasks = sys.argv[2].split(",") if len(sys.argv) > 2 and sys.argv[2] != "all" else None
    over = {k: ast.literal_eval(v) for k, v in (a.split("=", 1) for a in sys.argv[3:])}
    suite = over.pop("suite", "metaworld")
    profile = over.pop("profile", "quick-v3")
    jobs = over.pop("jobs", 1)
    over.setdefault("seeds", (0, 1, 2, 3, 4, 5, 500, 501, 502, 503))
    over.setdefault("val_seeds", (600, 601, 602, 603))
    over.setdefault("passk_seeds", 0)
    over.setdefault("scale_ns", ())
    over.setdefault("calib_seeds", 0)
    rep = run_suite(suite, profile, out, tasks=tasks, jobs=jobs, **over)
    print(open(f"{out}/report.md").read())

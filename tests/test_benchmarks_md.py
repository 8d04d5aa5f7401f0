"""BENCHMARKS.md is what benchmarks/render.py makes of the results records, byte for byte."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def test_benchmarks_md_is_the_render_of_the_results_records():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "render.py")], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    committed = (ROOT / "BENCHMARKS.md").read_text()
    assert committed == out, ("BENCHMARKS.md differs from the render of benchmarks/results/*.json: "
                              "run `python benchmarks/render.py --out BENCHMARKS.md`")
    assert len(committed.splitlines()) <= 370


def test_results_are_small_records_with_their_provenance():
    paths = sorted(RESULTS.iterdir())
    assert paths and all(p.suffix == ".json" for p in paths), "benchmarks/results/ holds only JSON"
    for path in paths:
        assert path.stat().st_size < 32_000, f"{path.name}: {path.stat().st_size} bytes"
        rec = json.loads(path.read_text())
        assert path.stem == rec["benchmark"]
        assert {"command", "date", "commit", "machine", "tables"} <= set(rec)
        assert {"cpu", "cores", "python", "packages"} <= set(rec["machine"])

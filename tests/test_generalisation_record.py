"""benchmarks/generalisation.py: a record is built up over runs with the same settings, and
one written with other settings is refused (or replaced on request) before anything runs."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def bench():
    spec = importlib.util.spec_from_file_location("gen_bench", ROOT / "benchmarks" / "generalisation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _cell(folder: Path, task: str, base: float, sva: float) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    cell = {"task": task, "policy": "noisy-expert", "success_rule": "info", "check": None,
            "falls_back": False, "seconds": {"total": 1.0}, "unfitted": {},
            "validation": {"sva": {"chosen": "margin=1"}},
            "arms": {"base": {"success": base, "return": 1.0, "sva_minus": sva - base,
                              "low": sva - base - 0.1, "high": sva - base + 0.1,
                              "sva_minus_return": 0.5, "return_low": 0.0, "return_high": 1.0},
                     "sva": {"success": sva, "return": 1.5}}}
    (folder / f"{task}__noisy-expert.json").write_text(json.dumps(cell))


def _run(bench, out: Path, rec: Path, *extra: str) -> None:
    bench.main(["--split", "held-out", "--out", str(out), "--finished", "--json", str(rec), *extra])


def test_runs_with_the_same_settings_add_cells_and_replace_the_ones_they_rerun(bench, tmp_path):
    rec = tmp_path / "rec.json"
    _cell(tmp_path / "a", "coffee-button-v3", 0.5, 0.75)
    _run(bench, tmp_path / "a", rec)
    _cell(tmp_path / "b", "dial-turn-v3", 0.0, 0.5)
    _run(bench, tmp_path / "b", rec)
    table = json.loads(rec.read_text())["tables"]["held-out"]
    assert [(r["task"], r["sva_success"]) for r in table["cells"]] == [
        ("coffee-button-v3", 0.75), ("dial-turn-v3", 0.5)]
    assert table["mean"]["sva_minus_base"] == pytest.approx((0.25 + 0.5) / 2)
    assert table["cells"][0]["kept"] == "margin=1"
    # the record keeps rates and intervals; the differences follow from the rates
    assert not [k for r in table["cells"] for k in r if k.endswith(("_diff", "_rdiff"))]
    _cell(tmp_path / "c", "coffee-button-v3", 0.5, 0.25)  # a rerun of a recorded cell replaces it
    _run(bench, tmp_path / "c", rec)
    table = json.loads(rec.read_text())["tables"]["held-out"]
    assert [(r["task"], r["sva_success"]) for r in table["cells"]] == [
        ("coffee-button-v3", 0.25), ("dial-turn-v3", 0.5)]
    assert table["mean"]["sva_minus_base"] == pytest.approx((-0.25 + 0.5) / 2)
    assert table["below_base"] == ["coffee-button-v3/noisy-expert"]


def test_a_record_with_other_settings_is_refused_untouched_or_replaced_on_request(bench, tmp_path):
    rec = tmp_path / "rec.json"
    _cell(tmp_path / "a", "coffee-button-v3", 0.5, 0.75)
    _run(bench, tmp_path / "a", rec)
    old = json.loads(rec.read_text())
    old["settings"]["rollout_depth"] = 99
    rec.write_text(json.dumps(old))
    before = rec.read_text()
    _cell(tmp_path / "b", "dial-turn-v3", 0.0, 0.5)
    with pytest.raises(SystemExit, match=r"rollout_depth: 99 there, \d+ here.*--replace"):
        _run(bench, tmp_path / "b", rec)
    assert rec.read_text() == before
    _run(bench, tmp_path / "b", rec, "--replace")
    new = json.loads(rec.read_text())
    assert new["settings"]["rollout_depth"] != 99
    assert [r["task"] for r in new["tables"]["held-out"]["cells"]] == ["dial-turn-v3"]


def test_a_ladder_run_is_its_own_record_with_the_demos_each_cell_was_cloned_from(bench, tmp_path):
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _generalisation_md import ladder_section

    folder = tmp_path / "a"
    _cell(folder, "lever-pull-v3", 0.25, 0.5)
    path = folder / "lever-pull-v3__noisy-expert.json"
    cell = json.loads(path.read_text())
    cell["bc_demos"] = {"episodes": 2, "validation_success": {"1": 0.0, "2": 0.375}}
    path.write_text(json.dumps(cell))
    rec = tmp_path / "rec.json"
    _run(bench, folder, rec, "--bc-ladder", "1,2,3")
    new = json.loads(rec.read_text())
    assert new["benchmark"] == "generalisation_bc_ladder" and new["settings"]["bc_ladder"] == [1, 2, 3]
    (row,) = new["tables"]["held-out"]["cells"]
    assert row["bc_episodes"] == 2 and row["bc_ladder"] == "1: 0.00, 2: 0.38"
    # the plain suite's record is another benchmark: its settings have no ladder
    with pytest.raises(SystemExit, match=r"bc_ladder: \[1, 2, 3\] there, \[\] here"):
        _run(bench, folder, rec)
    lines = ladder_section(new, lambda rec, table: ["(provenance)"])
    assert any("first number of clean scripted episodes in (1, 2, 3)" in ln for ln in lines)
    header = next(ln for ln in lines if ln.startswith("| task"))
    assert header.startswith("| task | policy | demos | base |")
    assert any(ln.startswith("| lever-pull | noisy-expert | 2 | 0.25 |") for ln in lines)

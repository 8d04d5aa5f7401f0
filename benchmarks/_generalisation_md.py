"""The generalisation section of BENCHMARKS.md (``benchmarks/render.py`` calls :func:`section`)."""

from __future__ import annotations

from typing import Any

from _record import md_table

COLUMNS = [("task", "task", ""), ("policy", "policy", ""), ("base", "base", "r"),
           ("sva", "sva", "r"), ("sva minus base, 95% CI", "d", "r"), ("no-mcts", "nm", "r"),
           ("paper", "pp", "r"), ("oracle", "or", "r"), ("ranking", "acc", "r"),
           ("validation kept", "kept", "")]
DEMOS = ("demos", "demos", "r")  # the ladder record's: the demonstrations a BC policy was cloned from


def _rate(row: dict[str, Any], arm: str, rule: str) -> str:
    if f"{arm}_success" not in row:
        return "-"
    if rule == "return":
        return f"{row[f'{arm}_return']:.1f}"
    return f"{row[f'{arm}_success']:.2f}"


def _rows(cells: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for r in cells:
        rule = r["rule"]
        if rule == "return":
            diff = r["sva_return"] - r["base_return"]
            d = f"{diff:+.1f} [{r['base_rlow']:+.1f}, {r['base_rhigh']:+.1f}]"
        else:
            diff = r["sva_success"] - r["base_success"]
            d = f"{diff:+.2f} [{r['base_low']:+.2f}, {r['base_high']:+.2f}]"
        out.append({"task": r["task"].removesuffix("-v3"), "policy": r["policy"],
                    "base": _rate(r, "base", rule), "sva": _rate(r, "sva", rule), "d": d,
                    "nm": _rate(r, "no-mcts", rule), "pp": _rate(r, "paper", rule),
                    "or": _rate(r, "oracle", rule),
                    "acc": "-" if r["ranking_accuracy"] is None else f"{r['ranking_accuracy']:.2f}",
                    "kept": r.get("kept") or "-", "demos": r.get("bc_episodes", "-")})
    return out


def _columns(cells: list[dict[str, Any]]) -> list[tuple[str, str, str]]:
    """The table's columns: the paper arm's only where some cell ran it, the demonstrations
    after the policy where the cells' BC policies were calibrated."""
    cols = COLUMNS if any("paper_success" in r for r in cells) else [c for c in COLUMNS if c[1] != "pp"]
    if any("bc_episodes" in r for r in cells):
        cols = [*cols[:2], DEMOS, *cols[2:]]
    return cols


def ladder_section(rec: dict[str, Any], provenance: Any, heading: str = "###") -> list[str]:
    """The tables of the ``generalisation_bc_ladder`` record: the same cells with BC policies
    cloned from a calibrated number of demonstrations."""
    s = rec["settings"]
    rungs = ", ".join(map(str, s["bc_ladder"]))
    intro = [
        "The same suite and settings, with each behaviour-cloned policy cloned from fewer "
        f"demonstrations: the first number of clean scripted episodes in ({rungs}) whose policy "
        f"alone reaches a success rate of {s['bc_min_success']} on the {len(s['val_seeds'])} "
        f"validation seeds, or {s['bc_ladder'][-1]} where none does (`GenSettings.bc_ladder`, "
        "`sva bench generalisation --bc-ladder`), so "
        "that the policy succeeds only some of the time, SVA's regime; the rule plays the base "
        "policy only, never an SVA arm. **demos**: the number it chose; the record's rows also "
        "give the validation success of each number tried (`bc_ladder`).", ""]
    return intro + _split_tables(rec, provenance, heading)


def section(rec: dict[str, Any], provenance: Any, heading: str = "###") -> list[str]:
    """The split tables of the generalisation record (held-out first)."""
    s = rec["settings"]
    lines = [
        "`sva bench generalisation` runs the library's defaults (the search on a smaller "
        "budget), nothing chosen per cell, on "
        "(task, policy) cells split once into tuning and held-out cells before any run "
        "(`sva_gym.suites.generalisation`): Meta-World tasks outside the `metaworld` suite with "
        f"the scripted expert plus per-chunk Gaussian noise (sigma {s['expert_sigma']}, "
        f"{s['chunk']}-step chunks; `noisy-expert`) and two policies behaviour-cloned from "
        f"{s['bc_episodes']} clean scripted episodes (`bc-gaussian`, `bc-diffusion`), and "
        f"Gymnasium MuJoCo tasks with a PPO agent trained for {s['ppo_steps']:,} steps (`ppo`). "
        f"Each cell searches {len(s['search_seeds'])} episodes ({s['num_candidates']} "
        f"candidates, {s['num_simulations']} simulations, depth {s['rollout_depth']}, "
        f"{s['horizon']}-step episodes), fits the default `QModel`, lets "
        f"`BestOfNPolicy.validate` choose the safe rule's margin or the policy alone on "
        f"{len(s['val_seeds'])} validation seeds, and plays N = {s['n']} on "
        f"{len(s['eval_seeds'])} evaluation seeds. **base**, **sva**, **no-mcts**, **oracle**: "
        "success (mean return for the return-based tasks, Hopper and Reacher); the interval is "
        "a paired bootstrap over the evaluation seeds; **ranking**: the Q-model's pairwise "
        "accuracy on its held-back searched states (0.5 = chance); **validation kept**: the "
        "option `validate` kept for SVA. The cells ran with `OMP_NUM_THREADS=1 sva bench "
        "generalisation --split SPLIT --jobs 2 --out DIR` (finished cells are kept when it is "
        "rerun); the command under each table wrote the record from them. **paper**: the SVA "
        "paper's Q-model recipe and act rule (`sva_gym.paper_preset`, "
        f"{s.get('paper_benchmark', 'simpler')}'s lambdas) fitted on the same searched samples, "
        "without validation. **oracle**: the best of "
        f"{s['oracle_n']} candidates by a {s['oracle_depth']}-decision simulator "
        "look-ahead (`OracleArm`); so short a look-ahead is no upper bound, and on a policy "
        "that already succeeds its greedy pick can do worse than the policy's own sample.", ""]
    return lines + _split_tables(rec, provenance, heading)


def _split_tables(rec: dict[str, Any], provenance: Any, heading: str) -> list[str]:
    lines: list[str] = []
    for split in ("held-out", "tuning"):
        t = rec["tables"].get(split)
        if not t:
            continue
        m = t["mean"]
        # + 0.0: a mean that rounds to zero reads +0.000, not -0.000
        mean = ", ".join(f"{k.replace('_', ' ')} {round(v, 3) + 0.0:+.3f}" for k, v in m.items()) or "-"
        n_success = sum(r["rule"] in ("info", "survive") for r in t["cells"])
        below = ", ".join(t["below_base"]) or "none"
        lines += [f"{heading} {split} cells ({len(t['cells'])})", "",
                  *provenance(rec, t),
                  *md_table(_columns(t["cells"]), _rows(t["cells"])), "",
                  f"Mean over the {n_success} success cells: {mean}. Cells whose interval lies below base: "
                  f"{below}.", *_no_paper(t["cells"]), ""]
    return lines


def _no_paper(cells: list[dict[str, Any]]) -> list[str]:
    if any("paper_success" in r for r in cells):
        return []
    return ["These cells ran before the suite's arms included `paper`: none of them has it."]

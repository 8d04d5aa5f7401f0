"""BENCHMARKS.md from the results records in ``benchmarks/results/*.json``.

    python benchmarks/render.py > BENCHMARKS.md
    python benchmarks/render.py --out BENCHMARKS.md

Every table comes from one record (``benchmarks/_record.py``) and names the command that
wrote it, the date, the commit and the machine. Sections go by topic: search cost (lockstep
search included), snapshot cost, collection scaling, Q-model latency, the Meta-World suite. The
benchmark scripts print their own tables with the functions here, so a script's output and
this page agree.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _generalisation_md import ladder_section  # noqa: E402
from _generalisation_md import section as generalisation_section  # noqa: E402
from _record import md_table  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
PACKAGES = {  # the versions each benchmark's provenance line names
    "search_overhead": ("numpy", "gymnasium", "mujoco", "metaworld"),
    "search_fingerprint": ("numpy", "gymnasium"),
    "snapshot_cost": ("numpy", "gymnasium", "mujoco", "metaworld", "robosuite",
                      "gymnasium-robotics"),
    "transformer_latency": ("torch", "transformers", "peft"),
    "metaworld": ("numpy", "torch", "gymnasium", "mujoco", "metaworld"),
    "batched_search": ("numpy", "gymnasium", "mujoco", "metaworld"),
    "image_qmodel": ("numpy", "torch", "mujoco", "metaworld"),
    "generalisation": ("numpy", "torch", "gymnasium", "mujoco", "metaworld", "stable-baselines3"),
    "generalisation_bc_ladder": ("numpy", "torch", "gymnasium", "mujoco", "metaworld"),
}
ARMS = {  # one sentence per arm of the Meta-World tables
    "base": "the frozen policy's single sample at every decision.",
    "sva": "SVA: the Q-model fitted on the search's samples scores the N candidates; lambda_u "
           "and lambda_p chosen per task on validation seeds.",
    "no-mcts": "the same Q-model fitted on the returns of plain policy rollouts on the search "
               "seeds, with the search's env-step budget (the ablation without MCTS targets).",
    "vote": "the medoid of the N candidates (majority vote without a Q-model).",
    "n1": "SVA's code path with N = 1 (the ablation without multiple candidates).",
    "preference": "a Bradley-Terry pairwise scorer (2 x 128 MLP) on candidate pairs from every "
                  "search node, ordered by their MCTS Q-values; lambdas 0.",
    "preference-root": "the same scorer on the search roots' pairs only, the form of the SVA "
                       "paper's RoboTwin preference baseline.",
    "preference-distance": "the same scorer with RoboMonkey-style single-step labels: each "
                           "node's candidates ordered by their distance to the candidate the "
                           "search valued highest there.",
    "oracle": "the simulator itself: each candidate executed from a snapshot and followed by "
              "`oracle_depth` policy decisions, the best discounted return (success first) "
              "wins; a reference for what a better verifier could pick, not deployable.",
    "paper": "the SVA paper's Q-model recipe and act rule (`sva_gym.paper_preset`, SimplerEnv's "
             "lambdas, exact-match log p) fitted on the same searched samples as `sva`: raw "
             "returns normalised by their mean and std, Smooth-L1 on the ensemble mean, one "
             "network of 5 heads of width 512, 5 epochs of batch 8 at lr 1e-4. The search is the "
             "profile's, not the paper's backup and budgets (`sva bench --preset paper` runs "
             "those).",
}


# ---------------------------------------------------------------- shared pieces


def load(results: Path = RESULTS) -> dict[str, dict[str, Any]]:
    """Every record under ``results``, by benchmark name."""
    recs = {}
    for path in sorted(results.glob("*.json")):
        rec = json.loads(path.read_text())
        recs[rec["benchmark"]] = rec
    return recs


def machine_line(m: dict[str, Any], packages: tuple[str, ...]) -> str:
    gpu = "no GPU" if not m.get("gpu") else m["gpu"]
    pk = ", ".join(f"{p} {m['packages'][p]}" for p in packages if p in m.get("packages", {}))
    return f"{m['cores']} CPU cores ({m['cpu']}), {gpu}; Python {m['python']}" + (
        f", {pk}" if pk else "")


def provenance(rec: dict[str, Any], table: dict[str, Any] | None = None,
               command: str | None = None) -> list[str]:
    """The command (a code block), then date, commit, machine and load in one line."""
    table = table or {}
    cmd = command or table.get("command") or rec["command"]
    load = ""
    if "load_start" in table:
        load = (f"; load average {table['load_start']:.2f} at the start, "
                f"{table['load_end']:.2f} at the end")
        if max(table["load_start"], table["load_end"]) > rec["machine"]["cores"]:
            load += (f", above the {rec['machine']['cores']} cores: other processes shared them, "
                     "so read the shares and ratios rather than the absolute rates and times")
    date = table.get("date", rec["date"])
    commit = table.get("commit", rec["commit"])
    return ["    " + cmd, "",
            f"Measured {date} at commit {commit} on "
            f"{machine_line(rec['machine'], PACKAGES.get(rec['benchmark'], ()))}{load}.", ""]


def terms(items: list[tuple[str, str]]) -> list[str]:
    return [f"* **{k}**: {v}" for k, v in items] + [""]


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def _ci(r: dict[str, Any], lo: str = "low", hi: str = "high") -> str:
    return f"[{r[lo]:+.3f}, {r[hi]:+.3f}]"


# ---------------------------------------------------------------- search_overhead.py

SEARCH_COLUMNS = [("env", "env", ""), ("sims", "sims", "d"), ("raw steps/s", "raw", "r"),
                  ("search steps/s", "search", "r"), ("search / raw", "search_over_raw", ".2f"),
                  ("in env + policy", "in", "r"), ("env", "e", "r"), ("policy", "p", "r"),
                  ("snapshot+restore", "s", "r"), ("other bookkeeping", "o", "r")]
SNAPSHOT_COLUMNS = [("env", "env", ""), ("step us", "step_us", ".1f"),
                    ("snapshot us", "snapshot_us", ".1f"), ("restore us", "restore_us", ".1f"),
                    ("(snapshot + restore) / step", "ratio", "r"),
                    ("raw state get us", "raw_get_us", ".2f"),
                    ("raw state set us", "raw_set_us", ".2f"), ("raw state", "raw_state", "")]
SCALING_COLUMNS = [("env", "env", ""), ("jobs", "jobs", "d"), ("workers", "workers", "d"),
                   ("wall s", "wall_s", ".1f"), ("env steps/s (wall)", "rate", "r"),
                   ("speed-up (wall)", "speed", "r"),
                   ("env steps per worker CPU-s", "cpu", "r"),
                   ("CPU-time speed-up", "cpu_speed", "r"), ("load (1 min)", "load", ".2f")]


def _search_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{**r, "raw": f"{r['raw_steps_per_s']:,.0f}", "search": f"{r['search_steps_per_s']:,.0f}",
             "in": f"**{_pct(r['in_env_policy'])}**", "e": _pct(r["env_share"]),
             "p": _pct(r["policy_share"]), "s": _pct(r["snapshot_share"]),
             "o": _pct(r["other_share"])} for r in rows]


def search_table(rec: dict[str, Any]) -> list[str]:
    t = rec["tables"]["search"]
    return [*provenance(rec, t), *md_table(SEARCH_COLUMNS, _search_rows(t["rows"])), ""]


def budget_table(rec: dict[str, Any]) -> list[str]:
    t = rec["tables"]["budget"]
    sims = sorted(int(k[3:]) for k in t["rows"][0] if k.startswith("us_"))
    cols = [("part", "part", "")] + [(f"{s} sims", f"us_{s}", ".1f") for s in sims]
    return [*provenance(rec, t),
            f"Exclusive wall time per simulation in microseconds (medians of {rec['reps']} "
            f"runs). Each timed call adds about {t['timer_cost_us']:.2f} us to its caller's "
            "row, so the rows sum to more than an untimed search; the rollout loop's row holds "
            "about 20 timed calls per simulation.", "", *md_table(cols, t["rows"]), ""]


def snapshot_table(rec: dict[str, Any]) -> list[str]:
    t = rec["tables"]["snapshot"]
    rows = [{**r, "ratio": _pct(r["snapshot_restore_over_step"])} for r in t["rows"]]
    return [*provenance(rec, t), *md_table(SNAPSHOT_COLUMNS, rows), ""]


def scaling_table(rec: dict[str, Any]) -> list[str]:
    t = rec["tables"]["scaling"]
    rows = [{**r, "rate": f"{r['steps_per_s']:,.0f}", "speed": f"{r['speedup']:.2f}x",
             "cpu": f"{r['cpu_steps_per_s']:,.0f}", "cpu_speed": f"{r['cpu_speedup']:.2f}x"}
            for r in t["rows"]]
    return [*provenance(rec, t), *md_table(SCALING_COLUMNS, rows), ""]


def search_overhead(rec: dict[str, Any], heading: str = "###") -> list[str]:
    """Every table of one ``search_overhead.py`` record (what the script prints)."""
    parts = {"search": ("Search throughput", search_table),
             "budget": ("Per-simulation budget (CartPole)", budget_table),
             "snapshot": ("Snapshot + restore of the wrapper stack", snapshot_table),
             "scaling": ("Collection from 1 to 2 workers", scaling_table)}
    out = []
    for key, (title, fn) in parts.items():
        if key in rec["tables"]:
            out += [f"{heading} {title}", "", *fn(rec)]
    return out


# ---------------------------------------------------------------- the other scripts


def fingerprint_table(rec: dict[str, Any]) -> list[str]:
    t = rec["tables"]["fingerprints"]
    cols = [("case", "case", ""), ("samples", "samples", "d"), ("SHA-256 (first 16 hex)", "h", "")]
    rows = [{**r, "h": f"`{r['sha256_16']}`"} for r in t["rows"]]
    return [*provenance(rec, t), *md_table(cols, rows), ""]


def snapshot_cost(rec: dict[str, Any], heading: str = "###") -> list[str]:
    """The table of one ``snapshot_cost.py`` record (what the script prints)."""
    t = rec["tables"]["envs"]
    cols = [("family", "family", ""), ("env", "env", ""), ("steps/s", "steps_per_s", ",.0f"),
            ("step us", "step_us", ".1f"), ("snapshot us", "snapshot_us", ".1f"),
            ("restore us", "restore_us", ".1f"), ("% of step", "pct_of_step", ".1f"),
            ("mj_getState us", "mj_get_us", ".2f"), ("mj_setState us", "mj_set_us", ".2f")]
    if "warm_pct_of_step" in t["rows"][0]:
        cols.insert(7, ("% back to back", "warm_pct_of_step", ".1f"))
    if any("adapter_pct_of_step" in r for r in t["rows"]):
        cols.insert(7, ("% via get_state", "adapter_pct_of_step", ".1f"))
    return [f"{heading} Snapshot + restore per simulator", "", *provenance(rec, t),
            *md_table(cols, t["rows"]), ""]


LATENCY_NAMES = {
    "minilm-embed": "MiniLM, observation as 4 input embeddings",
    "minilm-text": "MiniLM, observation as text",
    "decoder-cache": "decoder, text, shared prefix run once (KV cache)",
    "decoder-nocache": "decoder, text, no cache",
    "mlp": "the MLP `QModel` with its default settings",
}


def transformer_latency(rec: dict[str, Any], heading: str = "###") -> list[str]:
    """The table of one ``transformer_latency.py`` record (what the script prints)."""
    t = rec["tables"]["latency_ms"]
    models = [k for k in t["rows"][0] if k != "N"]
    tok = t.get("prompt_tokens", {})
    cols = [("N", "N", "d")] + [
        (f"{m} ({tok[m][0]}+{tok[m][1]})" if m in tok else m, m, ".1f") for m in models]
    return [f"{heading} Scoring latency against N (ms per `predict` call)", "",
            *provenance(rec, t), *md_table(cols, t["rows"]), ""]


BATCHED_COLUMNS = [("K", "K", "d"), ("decisions", "decisions", "d"),
                   ("sequential dec/s", "seq_dps", ".2f"), ("lockstep dec/s", "lock_dps", ".2f"),
                   ("speed-up", "sp", "r"), ("policy calls (seq / lockstep)", "calls", "r"),
                   ("items per call", "items_per_call", ".1f"),
                   ("lockstep env / policy / other", "ls", "r"),
                   ("sequential env / policy / other", "ss", "r"), ("identical", "same", "")]


def batched_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    def pct(x: dict[str, float]) -> str:
        return " / ".join(_pct(x[k]) for k in ("env", "policy", "other"))

    return [{**r, "sp": f"**{r['speedup']:.1f}x**", "calls": f"{r['seq_calls']:,} / {r['lock_calls']:,}",
             "ls": pct(r["lock_shares"]), "ss": pct(r["seq_shares"]),
             "same": "yes" if r["identical"] else "no"} for r in rows]


def batched_search(rec: dict[str, Any]) -> list[str]:
    """The table of one ``batched_search.py`` record (what the script prints)."""
    t = rec["tables"]["batched"]
    c = t["settings"]
    return [f"`LockstepSearch` over K Meta-World {c['task']} envs against K `SearchWrapper` searches "
            f"run one after another, the same {c['decisions']} searched decisions per env ({c['candidates']} "
            f"candidates, {c['sims']} simulations, rollouts of {c['depth']} decisions). The policy is the "
            f"scripted expert plus Gaussian noise (sigma {c['sigma']}) behind a wait of {c['fixed_ms']:g} ms "
            f"per call plus {c['item_ms']:g} ms per candidate; both timed in full. **other**: snapshots, "
            "restores, tree and samples; **identical**: the two gave the same samples.", "",
            *provenance(rec, t), *md_table(BATCHED_COLUMNS, batched_rows(t["rows"])), ""]


# ---------------------------------------------------------------- Meta-World suite

MW_ARM_COLUMNS = [("arm", "arm", ""), ("success", "success", ".3f"), ("episodes", "episodes", "d"),
                  ("sva minus it", "d", "r"), ("95% CI, episodes", "ci", ""),
                  ("95% CI, (run, task) cells", "cell", ""), ("only sva solved", "wins", "d"),
                  ("only it solved", "losses", "d")]


def _arm_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for r in rows:
        x = dict(r)
        if "diff" in r:
            x.update(d=f"{r['diff']:+.3f}", ci=_ci(r), cell=_ci(r, "cell_low", "cell_high"))
        else:
            x["arm"] = f"**{r['arm']}**"
        out.append(x)
    return out


def _wrap(command: str, width: int = 110) -> str:
    """A long shell command on continued lines of at most about ``width`` characters."""
    lines, cur = [], ""
    for word in command.split(" "):
        if cur and len(cur) + 1 + len(word) > width:
            lines.append(cur)
            cur = word
        else:
            cur = f"{cur} {word}" if cur else word
    return " \\\n        ".join([*lines, cur])


def _common_unlike(rec: dict[str, Any], names: list[str]) -> dict[str, Any]:
    runs = {r["run"]: r for r in rec["runs"]}
    u = [runs[n][f"settings_unlike_{rec['profile']}"] for n in names]
    return {k: v for k, v in u[0].items()
            if k not in ("arms_without", "arms_with", "not_recorded") and all(x.get(k) == v for x in u)}


def _pool_provenance(rec: dict[str, Any], t: dict[str, Any]) -> list[str]:
    """The pooling command, and when and where the runs themselves ran."""
    runs = {r["run"]: r for r in rec["runs"]}
    days = sorted({runs[n]["date"].split(" ")[0] for n in t["runs"]})
    when = days[0] if len(days) == 1 else f"{days[0]} to {days[-1]}"
    common = _common_unlike(rec, t["runs"])
    return ["    " + _wrap(t["command"]), "",
            f"Pooled {t['date']} at commit {t['commit']} from the runs' recorded files "
            f"({rec['source']}). The runs ran {when} on "
            f"{machine_line(rec['machine'], PACKAGES['metaworld'])} "
            f"({rec['machine']['threads']})" + (
                "; every one with `" + ", ".join(f"{k}={json.dumps(v)}" for k, v in common.items())
                + f"` unlike today's `{rec['profile']}`" if common else "")
            + "; each run's command, date, commit and settings are in the per-run table.", ""]


def _ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


def _settings_lines(s: dict[str, Any], profile: str) -> list[str]:
    q = s["qmodel"]
    a, b = s["split"]
    rule = {"paired": "the least regularised setting unless another beats it with a paired 95% "
                      "interval above 0",
            "best": "the highest validation success"}[s["lambda_select"]]
    return terms([
        (f"profile `{profile}`", f"{len(s['seeds'])} seeds per task by default "
         f"(`--seeds A:B` gives others), the first {a}/{a + b} searched, the rest held out; "
         f"every arm plays each held-out seed with {s['eval_repeats']} policy streams "
         "(the same noise for every arm)."),
        ("search", f"{s['num_candidates']} candidates per node, {s['num_simulations']} "
         f"simulations, rollouts of {s['rollout_depth']} decisions, gamma {s['gamma']}, "
         f"c_puct {s['c_puct']}, a `{s['search_prior']}` prior, a search at every "
         f"{_ordinal(s['search_every'])} decision of the search episodes."),
        ("Q-model", f"{q['members']} networks pooled into one ensemble, heads of width "
         f"{q['head_hidden']}, {q['epochs']} epochs, targets the MCTS Q-values centred per "
         f"state ({s['q_targets']}), regression plus a ranking loss (weight "
         f"{q['rank_loss_weight']})" + (", each network on a bootstrap resample of the searched "
                                        "states" if q.get("bootstrap_states") else "") + "."),
        ("act", f"N = {s['n']} candidates; lambda_u in {list(s['lambda_u_grid'])} x lambda_p in "
         f"{list(s['lambda_p_grid'])} chosen per task on validation seeds "
         f"{s['val_seeds'][0]}-{s['val_seeds'][-1]} x {s['val_repeats']} streams by the "
         f"`{s['lambda_select']}` rule ({rule})."),
    ])


def _unmeasured_arms(rec: dict[str, Any]) -> list[str]:
    """The arms described here that the record's runs did not have: named, with no numbers."""
    missing = [a for a in ARMS if a not in rec["profile_settings"]["arms"]]
    if not missing:
        return []
    return ["Arms of today's profiles that no run below had, so no table here has a number for "
            "them yet:", "", *terms([(f"`{a}`", ARMS[a]) for a in missing])]


def metaworld(rec: dict[str, Any], heading: str = "###") -> list[str]:
    profile = rec["profile"]
    t = rec["tables"]
    runs = {r["run"]: r for r in rec["runs"]}
    out = [f"{heading} The suite and the profile", "",
           "`sva bench metaworld` runs every task below with a bimodal noisy version of "
           "Meta-World's scripted expert as the frozen policy: with probability `bias_weight` "
           "a 5-step chunk comes from a mode whose x/y motion is offset by `bias` (which fails "
           "the task on its own), otherwise from the expert; both modes add one Gaussian draw "
           "of scale `sigma` per chunk.", "",
           *md_table([("task", "name", ""), ("sigma", "sigma", ""), ("noise", "noise", ""),
                      ("chunk", "chunk", "d"), ("bias", "bias", ""),
                      ("bias_weight", "bias_weight", "")], rec["suite_tasks"]), "",
           *_settings_lines(rec["profile_settings"], profile),
           "Arms (every table below):", "",
           *terms([(f"`{a}`", ARMS[a]) for a in rec["profile_settings"]["arms"]]),
           *_unmeasured_arms(rec),
           "Columns: **success** is the share of held-out episodes that reached the task's "
           "success flag; **sva minus it** is SVA's success minus the arm's on the same "
           "episodes (same task, seed and policy stream); **95% CI, episodes** resamples "
           "episodes (the searched data and fitted models held fixed); **95% CI, (run, task) "
           "cells** resamples whole (run, task) cells, each with its own search and fit, so it "
           "also counts how much a new search moves the difference; **only sva solved** / "
           "**only it solved** count the episodes where one of the two succeeded.", ""]
    d = t["default_run"]
    (name,) = d["runs"]
    out += [f"{heading} `quick` as configured (default seeds)", "",
            f"    {runs[name]['command']}", "",
            f"Ran {runs[name]['date']} at commit {runs[name]['commit']}, "
            f"{runs[name]['wall_seconds']:.0f} s wall time with `--jobs 2`, on "
            f"{machine_line(rec['machine'], PACKAGES['metaworld'])}; held-out seeds "
            f"{runs[name]['held_out_seeds']}. Pooled with:", "",
            *_pool_provenance(rec, d)[:2],
            *md_table(MW_ARM_COLUMNS, _arm_rows(d["arms"]["rows"])), ""]
    for key, title in (("held_out", "held-out runs on fresh seeds, pooled"),):
        x = t[key]
        n_ep = next(r["episodes"] for r in x["arms"]["rows"] if r["arm"] == "sva")
        prov = _pool_provenance(rec, x)
        prov[2] += (" The record (`benchmarks/results/metaworld.json`) also holds a pool of "
                    f"{len(t['confirmation']['runs'])} confirmation runs.")
        out += [f"{heading} {len(x['runs'])} {title}: {n_ep} episodes per arm", "",
                *prov, *md_table(MW_ARM_COLUMNS, _arm_rows(x["arms"]["rows"])), ""]
    sc = t["held_out"]["scale"]
    out += [f"{heading} Test-time scaling over the {sc['runs']} held-out runs", "",
            "Each scorer chooses among N of the policy's candidates at every decision, one "
            "policy stream per held-out seed: SVA with its chosen lambdas, the `preference` "
            "scorer with lambdas 0; the N = 1 rows are the policy's own sample for both.", "",
            *md_table([("N", "N", "d"), ("sva", "sva", ".3f"), ("preference", "preference", ".3f"),
                       ("episodes", "episodes", "d"), ("sva minus preference", "d", "r"),
                       ("95% CI, episodes", "ci", ""), ("95% CI, (run, task) cells", "cell", "")],
                      [{**r, "d": f"{r['diff']:+.3f}", "ci": _ci(r),
                        "cell": _ci(r, "cell_low", "cell_high")} for r in sc["rows"]]), ""]
    du = t["held_out"]["duel"]
    st = rec["profile_settings"]
    out += [f"{heading} SVA against the preference scorer, decision by decision "
            f"({du['runs']} of the held-out runs)", "",
            f"At every held-out decision both pick among the same {st['n']} candidates; where "
            f"they differ, each pick is rolled out {st['duel_rollouts']} times for "
            f"{st['duel_depth']} policy decisions from a snapshot with the same policy noise, "
            "and the **look-ahead return** is those rollouts' mean discounted return. "
            f"{du['decisions']:,} decisions, the two agree on {du['agreement']:.3f} of them "
            f"({du['disagreements']:,} disagreements).", "",
            *md_table([("look-ahead return", "what", ""), ("mean", "d", "r"),
                       ("95% CI, episodes", "ci", ""), ("95% CI, (run, task) cells", "cell", "")],
                      [{**r, "d": f"{r['diff']:+.3f}", "ci": _ci(r),
                        "cell": _ci(r, "cell_low", "cell_high")} for r in du["rows"]]), ""]
    return out


# ---------------------------------------------------------------- the page


def page(recs: dict[str, dict[str, Any]]) -> str:
    so = recs["search_overhead"]
    lines = [
        "# sva-gym benchmarks", "",
        "Generated by `python benchmarks/render.py --out BENCHMARKS.md` from the results "
        "records in `benchmarks/results/*.json`; do not edit it by hand. Every table gives the "
        "command that produced it (rerun it with `--json benchmarks/results/<name>.json`, then "
        "regenerate this page; the Meta-World record holds `pool_runs.py --json` over the "
        "run folders), when and at which commit it ran, and the machine. Sections: search "
        "cost, snapshot cost, collection scaling, Q-model latency, the Meta-World suite. "
        "Earlier results are in the git history.", "",
        "## Search cost", "",
        *terms([
            ("cartpole", "CartPole-v1 (`gym.make` stack) with the noisy heuristic of "
             "`examples/cartpole_policy.py`; **metaworld**: push-v3 (`make_metaworld`) with the "
             "scripted expert plus Gaussian noise sigma 1.0."),
            ("sims", "simulations per search; every search has 8 candidates per node, rollouts "
             "of 10 decisions, gamma 0.99, c_puct 2.0."),
            ("raw steps/s", "env steps per second of a plain `env.step(policy.sample(obs, 1)[0])` "
             "loop; **search steps/s**: simulated env steps per second inside "
             "`SearchWrapper.search`; **search / raw**: their ratio."),
            ("in env + policy", "the share of search time spent in `env.step` (**env**) and in "
             "the policy's `sample` / `log_prob` (**policy**); **snapshot+restore**: in "
             "`sva_gym.snapshot` / `restore`; **other bookkeeping**: the rest (tree walk, "
             "backup, samples)."),
        ]),
        f"### Search throughput (medians of {so['reps']} runs"
        + (", `--quick`: a third of the budgets)" if so.get("quick") else ")"), "",
        *search_table(so)]
    if "budget" in so["tables"]:
        lines += ["### Per-simulation budget (CartPole)", "", *budget_table(so)]
    if "search_fingerprint" in recs:
        lines += ["### Search fingerprints", "",
                  "A SHA-256 over every sample field, every search result and the real episode "
                  "of nine fixed-seed collections: a change that claims to leave the search as it "
                  "was must print the same lines (`search_fingerprint.py | diff - before.txt`).", "",
                  *fingerprint_table(recs["search_fingerprint"])]
    if "batched_search" in recs:
        lines += ["### Lockstep search with a slow policy", "", *batched_search(recs["batched_search"])]
    lines += ["## Snapshot cost", "",
              *terms([
                  ("step us", "one `env.step` after a restore; **snapshot us** / **restore us**: "
                   "`sva_gym.snapshot` / `sva_gym.restore` of the whole wrapper stack, RNG "
                   "included."),
                  ("raw state get / set us", "the simulator's own state copy (`mj_getState` / "
                   "`mj_setState`, or a copy of CartPole's `state` array), the floor a "
                   "snapshot cannot go under."),
              ]),
              "### The search's two envs (best batch of 25 calls)", "", *snapshot_table(so)]
    if "snapshot_cost" in recs:
        lines += snapshot_cost(recs["snapshot_cost"])[:2] + [
            "Random actions, timed in the order a search calls them (a snapshot, one step, a "
            "restore of that snapshot); each cost is the median over its calls; **% of step** "
            "is snapshot + restore over one step; **% back to back**: the same with the calls "
            "timed back to back, caches warm; **% via get_state**: the same rounds on a twin env, "
            "taking turns with the first, through the adapter's own `get_state` / `set_state` "
            "instead of the one-pass path of adapters with `state_parts`.", "",
        ] + snapshot_cost(recs["snapshot_cost"])[2:]
    if "scaling" in so["tables"]:
        q = so.get("quick")
        lines += ["## Collection scaling", "",
                  *terms([
                      ("jobs", "search episodes given to `sva_gym.parallel.run_dir.run_jobs`: "
                       f"CartPole 4 episodes of up to {60 if q else 200} decisions with 16 "
                       f"simulations, Meta-World push-v3 4 episodes of {12 if q else 40} "
                       "decisions with 8 simulations (8 candidates, rollouts of 10 decisions); "
                       "**workers**: processes; wall time includes starting the pool and each "
                       "worker's imports and env."),
                      ("env steps per worker CPU-s", "env steps per CPU-second of a worker "
                       "(`time.process_time` in the job), which other load does not change; "
                       "**CPU-time speed-up**: workers x that rate over the 1-worker rate, what "
                       "the workers would give on free cores."),
                  ]),
                  *scaling_table(so)]
    if "transformer_latency" in recs:
        lines += ["## Q-model latency", "",
                  "One `predict(obs, candidates)` call scores N candidates of one state "
                  "(Meta-World-shaped inputs: 39-d observation, 4-d action, an instruction), on "
                  "one CPU thread, median of the calls timed; the column heads give the prompt "
                  "tokens as prefix + candidate. The decoder is a random Qwen2 of MiniLM's size "
                  "(6 layers, d = 384).", "",
                  *terms([(f"`{k}`", v + ".") for k, v in LATENCY_NAMES.items()]),
                  *transformer_latency(recs["transformer_latency"])[2:]]
    if "image_qmodel" in recs:
        r = recs["image_qmodel"]
        b = r["tables"]["bytes"]
        lines += ["### The image Q-model (`ImageQModel`, pixels)", "",
                  f"The default small CNN on {b['size']} x {b['size']} camera frames of "
                  f"Meta-World {b['task']} plus the 39-d state, 4-d actions in 5-step chunks; one "
                  "`predict` call encodes the frame once and scores N candidates, one CPU "
                  "thread, median of the calls timed, the frame already drawn.", "",
                  *provenance(r),
                  "Milliseconds per `predict` call: " + ", ".join(
                      f"N = {x['n']}: {x['ms']:.2f}" for x in r["tables"]["latency"]["rows"])
                  + ".", "",
                  f"Bytes per sample ({b['samples']} searched samples): {b['memory']:,.0f} in "
                  f"memory (`ValueDataset.bytes_per_sample`, the frame as PNG), "
                  f"{b['disk']:,.0f} on disk (the Parquet files also share a state's frame "
                  f"between its candidates), against {b['raw_image']:,} for one raw frame.", ""]
    if "generalisation" in recs:
        lines += ["## Generalisation: tasks and policies never tuned on", "",
                  *generalisation_section(recs["generalisation"], provenance)]
    if "generalisation_bc_ladder" in recs:
        lines += ["### BC policies cloned from fewer demonstrations", "",
                  *ladder_section(recs["generalisation_bc_ladder"], provenance, heading="####")]
    lines += ["## Meta-World suite", "", *metaworld(recs["metaworld"])]
    while lines and lines[-1] == "":
        lines.pop()
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", help="write the page here instead of stdout")
    p.add_argument("--results", default=str(RESULTS), help="folder of the results records")
    args = p.parse_args(argv)
    text = page(load(Path(args.results)))
    if args.out:
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main()

"""The results file every benchmark script writes with ``--json PATH``.

A record is one small JSON object::

    {"benchmark": "snapshot_cost", "command": "python benchmarks/snapshot_cost.py ...",
     "date": "2026-12-19 21:04 UTC", "commit": "2b365b5", "machine": {...}, "tables": {...}}

``tables`` holds the numbers (rows as dicts); ``benchmarks/render.py`` turns the records
under ``benchmarks/results/`` into BENCHMARKS.md.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("numpy", "torch", "gymnasium", "mujoco", "metaworld", "robosuite",
            "gymnasium-robotics", "transformers", "peft")


def utc_now() -> str:
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _commit() -> str:
    """The checkout's short commit, with ``+changes`` when tracked files differ from it."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()

    try:
        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+changes" if dirty else "")


def machine(packages: tuple[str, ...] = PACKAGES) -> dict[str, Any]:
    """Cores, CPU model, Python and the installed versions of ``packages`` (absent ones left out)."""
    versions = {}
    for name in packages:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return {"cpu": _cpu_model(), "cores": os.cpu_count(), "gpu": None,
            "python": platform.python_version(), "packages": versions}


def load_average() -> float:
    return round(os.getloadavg()[0], 2)


def command(script: str, argv: list[str]) -> str:
    """The shell command that ran ``script`` (a path under the repository) with ``argv``."""
    rel = Path(script).resolve().relative_to(ROOT)
    return shlex.join(["python", str(rel), *argv])


def record(benchmark: str, script: str, argv: list[str], date: str, tables: dict[str, Any],
           **extra: Any) -> dict[str, Any]:
    """One results record; ``extra`` keys (load, notes) go next to ``tables``."""
    return {"benchmark": benchmark, "command": command(script, argv), "date": date,
            "commit": _commit(), "machine": machine(), **extra, "tables": tables}


def _rounded(obj: Any, digits: int = 5) -> Any:
    if isinstance(obj, float):
        return round(obj, digits)
    if isinstance(obj, dict):
        return {k: _rounded(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_rounded(v, digits) for v in obj]
    return obj


def dumps(obj: Any, indent: str = "") -> str:
    """JSON with one row per line: a list or dict whose compact form fits 200 characters
    stays inline, and a list of flat dicts (a table's rows) has one row per line. Floats are
    rounded to 5 decimals (the tables show at most 3)."""
    if not indent:
        obj = _rounded(obj)
    flat = json.dumps(obj)
    if len(flat) + len(indent) <= 200 or not isinstance(obj, (dict, list)) or not obj:
        return flat
    inner = indent + " "
    if isinstance(obj, list) and all(isinstance(v, dict) and not any(isinstance(x, (dict, list)) for x in v.values())
                                     for v in obj):  # table rows of scalars: one row per line, however long
        return "[\n" + ",\n".join(inner + json.dumps(v) for v in obj) + "\n" + indent + "]"
    if isinstance(obj, dict):
        items = [f"{inner}{json.dumps(k)}: {dumps(v, inner)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    return "[\n" + ",\n".join(inner + dumps(v, inner) for v in obj) + "\n" + indent + "]"


def write(path: str | Path, rec: dict[str, Any]) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(dumps(rec) + "\n")


def md_table(columns: list[tuple[str, str, str]], rows: list[dict[str, Any]]) -> list[str]:
    """Markdown lines: ``columns`` are ``(header, key, format)``; ``-`` where a key is missing.

    Format ``""`` is a left-aligned text column, ``"r"`` right-aligned text (numbers already
    formatted), anything else a format spec for a right-aligned number.
    """
    head = "| " + " | ".join(h for h, _, _ in columns) + " |"
    align = "|" + "|".join("---" if f == "" else "---:" for _, _, f in columns) + "|"
    lines = [head, align]
    for r in rows:
        cells = [("-" if r.get(k) is None else str(r[k]) if f in ("", "r") else format(r[k], f))
                 for _, k, f in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


if __name__ == "__main__":
    json.dump(machine(), sys.stdout, indent=1)

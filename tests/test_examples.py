"""End-to-end: the quickstart runs as a user runs it and SVA beats the base policy."""

import os
import re
import subprocess
import sys

import pytest
from conftest import ROOT


@pytest.mark.slow
def test_quickstart_sva_beats_the_base_policy():
    out = subprocess.run([sys.executable, "examples/quickstart.py"], cwd=ROOT, capture_output=True,
                         text=True, timeout=1200)
    assert out.returncode == 0, out.stderr[-2000:]
    rates = dict(re.findall(r"(base|SVA): held-out success ([0-9.]+)", out.stdout))
    assert set(rates) == {"base", "SVA"}, out.stdout
    assert float(rates["SVA"]) >= float(rates["base"]) + 0.2, out.stdout


@pytest.mark.slow
@pytest.mark.sim
def test_pixels_example_prints_base_pixels_and_state():
    pytest.importorskip("metaworld")
    pytest.importorskip("mujoco")
    args = ["--search-episodes", "1", "--validation-episodes", "1", "--eval-episodes", "1",
            "--epochs", "1", "--num-simulations", "4", "--max-steps", "50", "--size", "32"]
    out = subprocess.run([sys.executable, "examples/metaworld_pixels_sva.py", *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=600,
                         env={**os.environ, "OMP_NUM_THREADS": "1",
                              "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    assert out.returncode == 0, out.stderr[-2000:]
    rates = dict(re.findall(r"(expert alone|SVA from pixels|SVA from state) +([0-9.]+)", out.stdout))
    assert set(rates) == {"expert alone", "SVA from pixels", "SVA from state"}, out.stdout
    assert all(0.0 <= float(r) <= 1.0 for r in rates.values()), out.stdout
    split = re.findall(r"time per decision \((pixels|state).*rendering ([0-9.]+) ms, proposal "
                       r"([0-9.]+) ms, scoring ([0-9.]+) ms", out.stdout)
    assert {s[0] for s in split} == {"pixels", "state"}, out.stdout

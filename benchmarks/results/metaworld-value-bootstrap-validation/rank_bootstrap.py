"""Round 14: a ranking Q on the bootstrapped targets (validation only; after round 13).

Round 13 (``value_bootstrap.py``, ``summary.txt``) found that the bootstrapped targets lift
a pairwise-loss scorer (0.620 -> 0.758 over 384 episodes) and not ``quick``'s regression Q
(0.680 -> 0.674). This round asks whether SVA's own Q-model, trained mostly or only on the
within-state ranking of the bootstrapped targets, gets that gain, on fresh seeds 660-679 and
680-699: "sva-boot-rank" is ``quick``'s Q with ``value_loss_weight=0`` (the Bradley-Terry term
only; 5 state-bootstrap members x 5 heads) and "sva-boot-r10" the same with
``rank_loss_weight=10`` and the regression kept. The other arms as in round 13.

    OMP_NUM_THREADS=1 python rank_bootstrap.py OUT.jsonl [DRAW ...]

The search, the fits and the evaluation are round 13's (``value_bootstrap.one``), with
these draws and Q variants.
"""

from __future__ import annotations

from functools import partial

from value_bootstrap import main, one

DRAWS = {660: False, 680: False}  # fresh seeds: nothing stored to check against
VARIANTS = (("sva", False, {}), ("sva-boot-rank", True, {"value_loss_weight": 0.0}),
            ("sva-boot-r10", True, {"rank_loss_weight": 10.0}))

if __name__ == "__main__":
    main(partial(one, draws=DRAWS, variants=VARIANTS), DRAWS)

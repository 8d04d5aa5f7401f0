"""The ``paper`` preset: the SVA paper's method as written, beside the library's own defaults.

The library's defaults (:data:`~sva_gym.search.config.DEFAULTS`, :class:`~sva_gym.QModelConfig`,
:class:`~sva_gym.BestOfNPolicy`) are the recipe measured best on this project's benchmarks,
and they depart from the paper in several places (docs/paper.md lists each, with the
measurement behind it). :func:`paper_preset` gives the paper's own settings instead:

* **search**: PUCT ``Q + c_puct * P * sqrt(n(s)) / (1 + n(s,a))`` on the raw Q (no min-max
  normalisation), an unvisited edge at Q = 0, the prior ``P = pi(a|s)`` where the policy
  gives it (``prior="auto"``), rollouts of D decisions from every new leaf, and the paper's
  backup: the leaf's rollout return ``G(s_L)`` is averaged into every edge of the path
  (``Q <- Q + (G - Q) / n``, ``backup="leaf"``), the path's own rewards not added;
* **value**: targets the raw MCTS Q-values normalised by the dataset's mean and std
  (``targets="raw"``), Smooth-L1 between the ensemble mean and the target and nothing else
  (no per-head bootstrap loss, no ranking loss), 5 heads of
  ``Dropout(0.1) -> Linear(d, 512) -> GELU -> Linear(512, 1)``, AdamW with lr 1e-4,
  batch 8, 5 epochs, gradient clipping 1.0;
* **act**: ``argmax mu - lambda_u * sigma + lambda_p * log p`` with ``p`` the exact-match
  frequency of the candidate among the N (``frequency="exact"``, ``selection="score"``);
* **budgets** per benchmark (the paper's appendix tables): :data:`PAPER_BENCHMARKS`.

Where the paper needs a component this package does not have, the preset uses the nearest
one and says so in :attr:`PaperPreset.substitutes`: the MLP :class:`~sva_gym.QModel`
stands in for the Qwen3.5-0.8B + LoRA backbone (its width, 1024, is the paper's hidden size,
so the heads are the paper's ``Linear(1024, 512)``), and it trains in float32
(:meth:`PaperPreset.transformer_q_model` gives the transformer form, with bfloat16).

>>> import sva_gym
>>> p = sva_gym.paper_preset("simpler")
>>> p.search.num_candidates, p.search.num_simulations, p.search.rollout_depth, p.search.c_puct
(32, 256, 15, 4.0)
>>> p.search.backup, p.search.normalize_q, p.qmodel.targets, p.act.frequency
('leaf', False, 'raw', 'exact')
>>> (p.act.n, p.act.lambda_u, p.act.lambda_p)
(16, 0.1, 0.0)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from sva_gym.act.best_of_n import BestOfNPolicy
from sva_gym.search.config import SearchConfig
from sva_gym.value.qmodel import QModel, QModelConfig

__all__ = ["PAPER", "PAPER_ALIASES", "PAPER_BENCHMARKS", "ActConfig", "PaperBenchmark",
           "PaperPreset", "paper_preset", "paper_rule", "parse_preset"]


@dataclass(frozen=True)
class PaperBenchmark:
    """One row of the paper's search-stage and act-stage tables (its appendix)."""

    name: str
    proposer: str
    num_candidates: int  # search: candidates per expanded node
    num_simulations: int
    rollout_depth: int
    gamma: float
    c_puct: float
    n: int  # act: candidates per decision
    act_horizon: int  # the act table's "Horizon" column, as printed
    lambda_u: float
    lambda_p: float
    split: tuple[int, int]  # training : evaluation episodes (or seeds)
    splits_as_written: str


PAPER_BENCHMARKS: dict[str, PaperBenchmark] = {b.name: b for b in (
    PaperBenchmark("eb-habitat", "Qwen3.5", 16, 32, 10, 0.98, 2.0, 32, 10, 0.1, 0.1, (30, 20),
                   "episodes 1-30 searched, 31-50 evaluated"),
    PaperBenchmark("eb-navigation", "Qwen3.5", 16, 32, 10, 0.98, 2.0, 32, 6, 0.1, 0.1, (36, 24),
                   "episodes 1-36 searched, 37-60 evaluated"),
    PaperBenchmark("simpler", "pi0", 32, 256, 15, 0.99, 4.0, 16, 4, 0.1, 0.0, (15, 9),
                   "15 seeds searched, 9 held-out seeds evaluated"),
    PaperBenchmark("robotwin", "pi0.5", 16, 256, 100, 0.99, 4.5, 16, 32, 0.0, 0.0, (30, 20),
                   "30 seeds searched, 20 held-out seeds evaluated"),
)}
"""The paper's per-benchmark settings by name: EmbodiedBench's EB-Habitat and EB-Navigation
(discrete high-level skills), SimplerEnv (pi0, continuous chunks) and RoboTwin 2.0 (pi0.5)."""

PAPER_ALIASES = {"embodied": "eb-habitat", "simplerenv": "simpler", "robotwin2": "robotwin"}
"""Other names :func:`paper_preset` takes (``"embodied"``: the smaller EmbodiedBench budget)."""


@dataclass(frozen=True)
class ActConfig:
    """The act stage's settings: :class:`~sva_gym.BestOfNPolicy`'s keyword arguments."""

    n: int = 16
    lambda_u: float = 0.1
    lambda_p: float = 0.1
    frequency: str = "exact"

    def kwargs(self) -> dict[str, Any]:
        """``BestOfNPolicy`` keyword arguments: these fields and :func:`paper_rule`."""
        return {**dataclasses.asdict(self), **paper_rule()}


def paper_rule() -> dict[str, Any]:
    """``BestOfNPolicy`` (and ``BestOfNArm``) keyword arguments for the paper's selection: the
    plain ``argmax`` of the score, not the library's default safe rule."""
    return {"selection": "score"}


def _paper_qmodel() -> QModelConfig:
    # check_fraction=0: every searched sample is fitted (the paper holds none back to check the
    # model against the policy's sample)
    return QModelConfig(
        backbone="mlp", hidden=1024, layers=2, num_heads=5, members=1, head_hidden=512,
        dropout=0.1, lr=1e-4, weight_decay=0.0, batch_size=8, epochs=5, val_fraction=0.0,
        check_fraction=0.0, grad_clip=1.0, bootstrap=False, bootstrap_states=False,
        min_visits=1, weight_by_visits=False, head_loss_weight=0.0, rank_loss_weight=0.0,
        value_loss_weight=1.0, targets="raw",
    )


@dataclass(frozen=True)
class PaperPreset:
    """The paper's settings for one benchmark: search, Q-model and act.

    Attributes:
        benchmark: the paper's benchmark whose budgets and lambdas these are
            (:data:`PAPER_BENCHMARKS`).
        search: the :class:`~sva_gym.SearchConfig` (``SearchWrapper.from_config``).
        qmodel: the :class:`~sva_gym.QModelConfig` (``QModel(**asdict(qmodel))``).
        act: the :class:`ActConfig` (``BestOfNPolicy`` keyword arguments).
        transformer: :class:`~sva_gym.value.TransformerQConfig` fields of the paper's
            transformer Q-model (LoRA r 16, alpha 32, dropout 0.05, bfloat16; its
            ``model_path`` is yours to give).
        split: the paper's ratio of searched to evaluated episodes for the benchmark.
        act_horizon: the act table's "Horizon" column. The paper does not define it (the
            action chunk's length, or the decisions per episode); the preset records it
            and applies it nowhere: a chunk's length is the policy's.
        substitutes: what the paper uses that this package does not have, and what the
            preset uses instead.
        unstated: settings the paper does not give, and the value the preset takes.
    """

    benchmark: str
    search: SearchConfig
    qmodel: QModelConfig
    act: ActConfig
    transformer: dict[str, Any] = field(default_factory=dict)
    split: tuple[int, int] = (3, 2)
    act_horizon: int | None = None
    substitutes: tuple[str, ...] = ()
    unstated: tuple[str, ...] = ()

    def search_wrapper(self, env: Any, policy: Any, **kwargs: Any) -> Any:
        """A :class:`~sva_gym.SearchWrapper` with :attr:`search`; ``kwargs`` are its other
        arguments (``dataset``, ``seed``, ``task``, ...)."""
        from sva_gym.search.wrapper import SearchWrapper

        return SearchWrapper.from_config(env, policy, self.search, **kwargs)

    def q_model(self, *, progress: bool = True, **overrides: Any) -> QModel:
        """An unfitted :class:`~sva_gym.QModel` with :attr:`qmodel` (``overrides`` replace fields)."""
        return QModel(progress=progress, **{**dataclasses.asdict(self.qmodel), **overrides})

    def transformer_q_model(self, model_path: str, **overrides: Any) -> Any:
        """An unfitted :class:`~sva_gym.TransformerQModel` over the local backbone at
        ``model_path``, with :attr:`transformer` (``overrides`` replace fields)."""
        from sva_gym.value.transformer.model import TransformerQModel

        return TransformerQModel(**{**self.transformer, "model_path": model_path, **overrides})

    def best_of_n(self, policy: Any, q_model: Any, **overrides: Any) -> BestOfNPolicy:
        """A :class:`~sva_gym.BestOfNPolicy` with the paper's act rule (:attr:`act`)."""
        return BestOfNPolicy(policy, q_model, **{**self.act.kwargs(), **overrides})


SUBSTITUTES = (
    "backbone: the paper's Q-model is Qwen/Qwen3.5-0.8B with LoRA adapters and a <|VALUE|> "
    "token; the preset's QModel is an MLP backbone (2 layers of width 1024, the paper's hidden "
    "size) trained from scratch; transformer_q_model() is the transformer form",
    "precision: the paper trains in bfloat16 mixed precision; the MLP QModel trains in float32 "
    "(the transformer form loads its backbone in bfloat16)",
)
UNSTATED = (
    "AdamW weight decay: not given; 0.0 (TransformerQConfig's default)",
    "unvisited edges in PUCT: not given; Q = 0, the initialisation of the MCTS the paper cites",
    "the real episode's move after a search: not given; the most visited root edge",
    "identical candidates: not said; the search keeps one edge per distinct candidate, its prior "
    "pi(a|s) normalised over the node's distinct candidates (a density for continuous policies)",
    "history length: the prompt holds 'recent interaction history' of unstated length; the "
    "search's 4 actions",
    "checkpoint: 5 epochs, no held-out episodes; QModel keeps the epoch of lowest training loss",
)


def paper_preset(benchmark: str = "eb-habitat") -> PaperPreset:
    """The paper's settings for ``benchmark`` (a key of :data:`PAPER_BENCHMARKS` or
    :data:`PAPER_ALIASES`); the default is EB-Habitat, the paper's smallest search budget.

    Raises:
        ValueError: an unknown benchmark name (the message lists the names).
    """
    name = PAPER_ALIASES.get(benchmark, benchmark)
    if name not in PAPER_BENCHMARKS:
        raise ValueError(f"unknown paper benchmark {benchmark!r}; expected one of "
                         f"{', '.join(map(repr, [*PAPER_BENCHMARKS, *PAPER_ALIASES]))}")
    b = PAPER_BENCHMARKS[name]
    search = SearchConfig(
        num_candidates=b.num_candidates, num_simulations=b.num_simulations,
        rollout_depth=b.rollout_depth, rollout_horizon="leaf", prior="auto", gamma=b.gamma,
        c_puct=b.c_puct, action_selection="visits", reuse_tree=False, normalize_q=False,
        backup="leaf", unvisited_q="zero",
    )
    qmodel = _paper_qmodel()
    transformer = dict(
        lora_r=16, lora_alpha=32, lora_dropout=0.05, num_heads=5, head_hidden=512, dropout=0.1,
        lr=1e-4, weight_decay=0.0, batch_size=8, epochs=5, grad_clip=1.0, dtype="bfloat16",
        bootstrap=False, head_loss_weight=0.0, rank_loss_weight=0.0, value_loss_weight=1.0,
        val_fraction=0.0, history_len=search.history_len,
    )
    return PaperPreset(
        benchmark=name, search=search, qmodel=qmodel,
        act=ActConfig(n=b.n, lambda_u=b.lambda_u, lambda_p=b.lambda_p, frequency="exact"),
        transformer=transformer, split=b.split, act_horizon=b.act_horizon,
        substitutes=SUBSTITUTES, unstated=UNSTATED,
    )


PAPER = paper_preset()
"""The paper's settings with EB-Habitat's budget and lambdas (16 candidates, 32 simulations,
depth 10, gamma 0.98, c_puct 2.0; N = 32, lambda_u = lambda_p = 0.1)."""



def parse_preset(text: str) -> PaperPreset:
    """``"paper"`` or ``"paper:BENCHMARK"`` (the ``sva --preset`` value) -> its preset.

    >>> parse_preset("paper:robotwin").act.lambda_u
    0.0

    Raises:
        ValueError: not ``paper``, or an unknown benchmark.
    """
    name, _, bench = text.partition(":")
    if name != "paper":
        raise ValueError(f"unknown preset {text!r}; expected 'paper' or 'paper:BENCHMARK' with "
                         f"BENCHMARK one of {', '.join([*PAPER_BENCHMARKS, *PAPER_ALIASES])}")
    return paper_preset(bench) if bench else PAPER

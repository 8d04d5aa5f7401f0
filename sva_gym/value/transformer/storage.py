"""The file of a transformer Q-model: adapters, heads, new embeddings and normalisation, bound to its backbone.

:class:`TransformerStorage` gives :class:`~sva_gym.value.transformer.model.TransformerQModel`
its :meth:`~TransformerStorage.save` and :meth:`~TransformerStorage.load`. One
file holds what was trained (LoRA weights, value heads, the new token
embeddings, the observation projection) with the config, dataset info,
instruction, action tokenizer and normalisation, but not the backbone: that is
recorded by path and SHA-256 of its weight files, and loading refuses a missing
or different backbone (:class:`~sva_gym.value.transformer.backbone.BackboneMismatchError`).
A model with a vision tower records the tower the same way and adds its image projection;
its file is format version 2 (version 1: no tower, the layout of before).
"""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path
from typing import Self

import numpy as np

from sva_gym.data.dataset import DatasetInfo
from sva_gym.errors import DatasetError, import_torch
from sva_gym.value.base import read_model_file
from sva_gym.value.transformer.action_tokens import ActionTokenizer
from sva_gym.value.transformer.backbone import BackboneMismatchError, backbone_hash

__all__ = ["FORMAT", "FORMAT_VERSION", "VISION_FORMAT_VERSION", "TransformerStorage"]

FORMAT = "sva-gym/transformer-qmodel"
FORMAT_VERSION = 1
VISION_FORMAT_VERSION = 2  # with a vision tower: its path and hash, the vision config fields
_VISION_FIELDS = ("vision_path", "image_key", "image_tokens", "instruction_key")


def _check_weights(kind: str, path: Path, where: Path, recorded: dict, option: str) -> None:
    """The model directory ``where`` exists and hashes as ``recorded``, or a clear error."""
    if not (where / "config.json").is_file():
        raise FileNotFoundError(
            f"the {kind} of {path} is not at {where} (recorded path {recorded['path']}); "
            f"pass {option}= with the directory of the same model"
        )
    digest = backbone_hash(where)
    if digest != recorded["sha256"]:
        raise BackboneMismatchError(
            f"the {kind} at {where} has weights sha256 {digest[:12]}..., but {path} was "
            f"trained on {recorded['sha256'][:12]}... ({recorded['path']}); load it onto "
            f"the same {kind}"
        )


class TransformerStorage:
    """Saving and loading, a mixin of :class:`~sva_gym.value.transformer.model.TransformerQModel`.

    It uses the model's ``config``, ``info``, ``instruction``, ``action_tokenizer``,
    ``norm``, ``history`` and ``net``, its ``_trainable_state``, ``_set_layout`` and
    ``_build``, and the file handling of :class:`~sva_gym.value.base.Scorer` (``write``,
    ``_check_version``).
    """

    def save(self, path: str | os.PathLike) -> Path:
        """Write adapters, heads, new embeddings and normalisation (not the backbone) to one file.

        The backbone (and the vision tower, if any) is recorded by path and SHA-256 of its
        weight files.
        """
        torch = import_torch()
        self._require_fitted()
        cfg = asdict(self.config)
        if cfg["lora_target_modules"] is not None:
            cfg["lora_target_modules"] = list(cfg["lora_target_modules"])
        vision = cfg["vision_path"] is not None
        if not vision:
            for name in _VISION_FIELDS:
                if name != "instruction_key":  # dict observations without a tower read it
                    cfg.pop(name)
            if cfg["instruction_key"] == "instruction":
                cfg.pop("instruction_key")
        payload = {
            "version": VISION_FORMAT_VERSION if vision else FORMAT_VERSION,
            "config": cfg,
            "backbone": {"path": self.config.model_path, "sha256": backbone_hash(self.config.model_path)},
            "info": self.info.to_json(),
            "instruction": self.instruction,
            "action_tokenizer": self.action_tokenizer.state() if self.action_tokenizer else None,
            "norm": {k: torch.from_numpy(np.asarray(v)) for k, v in self.norm.items()},
            "state_dict": self._trainable_state(),
            "history": self.history,
        }
        if vision:
            payload["vision"] = {"path": self.config.vision_path,
                                 "sha256": backbone_hash(self.config.vision_path)}
        return self.write(payload, path)

    @classmethod
    def load(cls, path: str | os.PathLike, *, model_path: str | os.PathLike | None = None,
             vision_path: str | os.PathLike | None = None, progress: bool = True) -> Self:  # fmt: skip
        """Read a model written by :meth:`save` onto its backbone (and vision tower).

        Args:
            path: the saved file.
            model_path: the backbone directory, if it moved (its weights must hash the same).
            vision_path: the vision tower's directory, if it moved (likewise).

        Raises:
            FileNotFoundError: no file at ``path``, or the backbone or tower directory is missing.
            BackboneMismatchError: the backbone's or tower's weights differ from the recorded ones.
        """
        path, payload = read_model_file(path, "TransformerQModel", (FORMAT,))
        return cls.from_payload(payload, path, model_path=model_path, vision_path=vision_path,
                                progress=progress)  # fmt: skip

    @classmethod
    def from_payload(cls, payload: dict, path: Path, *, model_path: str | os.PathLike | None = None,
                     vision_path: str | os.PathLike | None = None, progress: bool = True) -> Self:
        """The model held by a file's ``payload``, on its backbone (see :meth:`load`)."""
        cls._check_version(payload, path)
        recorded = payload["backbone"]
        where = Path(model_path) if model_path is not None else Path(recorded["path"])
        _check_weights("backbone", path, where, recorded, "model_path")
        cfg = dict(payload["config"], model_path=str(where))
        tower = payload.get("vision")
        if tower is not None:
            at = Path(vision_path) if vision_path is not None else Path(tower["path"])
            _check_weights("vision tower", path, at, tower, "vision_path")
            cfg["vision_path"] = str(at)
        elif vision_path is not None:
            raise ValueError(f"{path} is a TransformerQModel without a vision tower; "
                             "load it without vision_path=")
        model = cls(progress=progress, **cfg)
        model.info = DatasetInfo.from_json(payload["info"])
        model.instruction = payload.get("instruction")
        model.norm = {k: v.numpy() for k, v in payload["norm"].items()}
        if payload.get("action_tokenizer"):
            model.action_tokenizer = ActionTokenizer.from_state(payload["action_tokenizer"])
        model._set_layout()
        model._build()
        missing, unexpected = model.net.load_state_dict(payload["state_dict"], strict=False)
        trainable = {n for n, p in model.net.named_parameters() if p.requires_grad}
        if unexpected or trainable - set(payload["state_dict"]):
            raise DatasetError(
                f"{path}: weights do not fit this architecture (unexpected {unexpected[:3]}, "
                f"missing {sorted(trainable - set(payload['state_dict']))[:3]})"
            )
        model.net.eval()
        model.history = payload.get("history", [])
        return model

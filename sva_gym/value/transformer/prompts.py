"""The prompts of the transformer Q-model: token ids of a state and its candidate actions.

One prompt per candidate::

    [CLS] task: <instruction> observation: [<IMG> x m] <OBS> x k   history: <ACT> .. </ACT> ...
          action: <ACT> <ACT_i> ... </ACT> <VALUE>

:class:`TransformerPrompts` builds them for :class:`~sva_gym.value.transformer.model.TransformerQModel`:
the image (``<IMG>`` slots for the projected vision-tower features, with a tower only),
the normalised observation (``<OBS>`` slots for the ``embed`` encoding, compact integers
for ``text``; none when a dict observation has no vector entry), the actions (FAST-style
``<ACT_i>`` tokens for continuous candidates, text otherwise), the shared prefix up to
``action:``, and the padded batch of id rows with the position of each ``<VALUE>``.
"""

from __future__ import annotations

import numpy as np

from sva_gym.data.dataset import Sample
from sva_gym.errors import import_torch
from sva_gym.value.transformer.action_tokens import ACTION_END, ACTION_START, discrete_action_text

__all__ = ["IMAGE_TOKEN", "OBS_TOKEN", "VALUE_TOKEN", "TransformerPrompts"]

VALUE_TOKEN, OBS_TOKEN, IMAGE_TOKEN = "<VALUE>", "<OBS>", "<IMG>"


class TransformerPrompts:
    """Prompt token ids, a mixin of :class:`~sva_gym.value.transformer.model.TransformerQModel`.

    It reads the model's ``config``, ``info``, ``norm``, ``tokenizer``,
    ``action_tokenizer``, ``new_tokens`` (ids of the new tokens), ``max_length``
    (the backbone's positions) and ``_text_cache``.
    """

    def _uses_fast(self) -> bool:
        if self.config.action_encoding == "auto":
            return self.info.discrete_n is None and len(self.info.action_shape) > 0
        return self.config.action_encoding == "fast"

    def _text_ids(self, text: str) -> list[int]:
        ids = self._text_cache.get(text)
        if ids is None:  # a few short fixed strings per model: labels, instructions, numbers
            ids = self._text_cache[text] = tuple(
                self.tokenizer(text, add_special_tokens=False)["input_ids"])
        return list(ids)

    def _action_ids(self, actions: np.ndarray) -> list[list[int]]:
        """Token ids of ``[N, *action_shape]`` actions, each wrapped in ``<ACT> .. </ACT>``."""
        start, end = self.new_tokens[ACTION_START], self.new_tokens[ACTION_END]
        if self._uses_fast():
            codes = self.action_tokenizer.encode(actions) + self.new_tokens["<ACT_0>"]
            return [[start, *row.tolist(), end] for row in codes]
        if self.info.discrete_n is not None:
            return [[start, *self._text_ids(discrete_action_text(a)), end] for a in actions]
        flat = np.asarray(actions, np.float64).reshape(len(actions), -1)
        return [[start, *self._text_ids(" ".join(f"{v:.2f}" for v in a)), end] for a in flat]

    def _obs_z(self, obs: np.ndarray) -> np.ndarray:
        """``[N, kept]`` normalised observations (constant dimensions dropped)."""
        flat = obs.reshape(len(obs), -1)
        z = (flat - self.norm["obs_mean"]) / self.norm["obs_std"]
        return z[:, self.norm["obs_keep"]].astype(np.float32)

    def _prefix_ids(self, obs_z: np.ndarray, instruction: str | None,
                    history: np.ndarray | None) -> list[int]:  # fmt: skip
        tok = self.tokenizer
        ids = [tok.cls_token_id] if tok.cls_token_id is not None else (
            [tok.bos_token_id] if tok.bos_token_id is not None else [])  # fmt: skip
        if instruction:
            ids += self._text_ids(f"task: {instruction}")
        ids += self._text_ids("observation:")
        if self.config.vision_path is not None:
            ids += [self.new_tokens[IMAGE_TOKEN]] * self.config.image_tokens
        if self.config.obs_encoding == "embed":
            if obs_z.size:
                ids += [self.new_tokens[OBS_TOKEN]] * self.config.obs_tokens
        else:
            ints = np.clip(np.rint(10 * obs_z), -99, 99).astype(int)
            ids += list(tok(" ".join(map(str, ints)), add_special_tokens=False)["input_ids"])
        k = self.config.history_len
        if k > 0:
            ids += self._text_ids("history:")
            if history is not None and len(history):
                h = np.asarray(history, np.float64)[-k:]
                for row in self._action_ids(h.reshape(len(h), *self.info.action_shape)):
                    ids += row
        ids += self._text_ids("action:")
        return ids

    def _sample_ids(self, s: Sample, obs_z: np.ndarray, instruction: str | None = None) -> list[int]:
        """A sample's prompt; ``instruction`` (default: the sample's own) in the task section."""
        prefix = self._prefix_ids(obs_z, instruction if instruction is not None else s.instruction,
                                  s.history)  # fmt: skip
        return prefix + self._action_ids(np.asarray(s.action, np.float64)[None])[0] + [
            self.new_tokens[VALUE_TOKEN]]  # fmt: skip

    def _check_length(self, length: int) -> None:
        if self.max_length is not None and length > self.max_length:
            raise ValueError(
                f"a prompt of {length} tokens exceeds the backbone's {self.max_length} positions; "
                "use obs_encoding='embed', a shorter history_len or a shorter instruction"
            )

    def _collate(self, seqs: list[list[int]], obs_z: np.ndarray, image=None):
        """``(ids, mask, value_pos, obs_z, image)`` tensors of padded rows; ``image``: ``[b, F]``
        projected into the ``<IMG>`` slots (a tensor, or ``None``)."""
        torch = import_torch()
        length = max(map(len, seqs))
        self._check_length(length)
        pad = self.tokenizer.pad_token_id or 0
        ids = torch.full((len(seqs), length), pad, dtype=torch.long)
        mask = torch.zeros((len(seqs), length), dtype=torch.long)
        for i, s in enumerate(seqs):
            ids[i, : len(s)] = torch.tensor(s)
            mask[i, : len(s)] = 1
        value_pos = torch.tensor([len(s) - 1 for s in seqs])
        dev = self.config.device
        return ids.to(dev), mask.to(dev), value_pos.to(dev), torch.from_numpy(obs_z).to(dev), image

"""How a transformer Q-model reads its observations: arrays, or dicts of vectors, one image and an instruction.

Of a Gymnasium ``Dict`` observation (:mod:`sva_gym.data.obs`), :class:`ObsLayout` takes

* every numeric vector entry (``"state"`` and any other, keys sorted), flattened and
  concatenated: the observation the ``<OBS>`` tokens read;
* the image entry ``image_key`` (uint8 ``[H, W, C]``), when the model has a vision tower;
* the string entry ``instruction_key``, if present: the instruction of the prompt.

A layout with image entries the model would not read is refused, so a camera is never
dropped silently. :class:`TransformerInputs` gives
:class:`~sva_gym.value.transformer.model.TransformerQModel` the observation vectors,
instructions and image features of its prompts (every distinct state's image through the
:class:`~sva_gym.value.transformer.vision.VisionTower` once).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sva_gym.data.dataset import DatasetInfo, ValueDataset
from sva_gym.data.obs import distinct_states
from sva_gym.errors import DatasetError, import_torch
from sva_gym.value.transformer.vision import VisionTower

__all__ = ["ObsLayout", "TransformerInputs"]


@dataclass(frozen=True)
class ObsLayout:
    """The entries of a dict observation that a transformer Q-model reads.

    Attributes:
        vector_keys: numeric entries, concatenated into the ``<OBS>`` observation.
        image_key: the image read by the vision tower (``None``: no tower).
        image_shape: its ``[H, W, C]``.
        instruction_key: the string entry used as the instruction, if the observations have it.
    """

    vector_keys: tuple[str, ...]
    image_key: str | None
    image_shape: tuple[int, ...] | None
    instruction_key: str | None

    @classmethod
    def of(cls, info: DatasetInfo, *, image_key: str | None, instruction_key: str) -> ObsLayout:
        """The layout of ``info``'s dict observations; ``image_key=None`` for a model without a
        vision tower.

        Raises:
            DatasetError: the image entry is missing or not a uint8 image, or there are images
                the model would not read.
        """
        keys = {k.name: k for k in info.obs_keys or ()}
        images = sorted(n for n, k in keys.items() if k.encoding == "png")
        if image_key is None and images:
            raise DatasetError(
                f"the observations hold images {images}, which this TransformerQModel does not "
                "read: pass vision_path= (a local vision tower such as a CLIPVisionModel "
                "directory) to read one, or fit on dataset.select_obs('state') for the proprio alone"
            )
        if image_key is not None:
            if image_key not in keys:
                raise DatasetError(
                    f"the dataset's observations have no {image_key!r} entry (they have "
                    f"{sorted(keys)}); set TransformerQModel(image_key=...) to the camera entry"
                )
            if keys[image_key].encoding != "png":
                k = keys[image_key]
                raise DatasetError(f"entry {image_key!r} is {k.dtype}{list(k.shape)}, not a "
                                   "uint8 [H, W, C] image")
            others = [n for n in images if n != image_key]
            if others:
                raise DatasetError(
                    f"the observations hold images {others} besides {image_key!r}; this "
                    "TransformerQModel reads one image entry (image_key=): drop the others"
                )
        vectors = tuple(n for n in sorted(keys) if keys[n].encoding == "list")
        instr = instruction_key if instruction_key in keys and keys[instruction_key].encoding == "str" else None
        return cls(vectors, image_key, keys[image_key].shape if image_key else None, instr)

    # -- one observation ------------------------------------------------------------------
    def check(self, obs: Any) -> Mapping:
        """``obs`` as a mapping with every entry the model reads, or a ValueError naming them."""
        if not isinstance(obs, Mapping):
            raise ValueError(
                "this TransformerQModel was fitted on dict observations; got "
                f"{type(obs).__name__} {np.shape(obs)}"
            )
        wanted = [*self.vector_keys, *([self.image_key] if self.image_key else [])]
        missing = [k for k in wanted if k not in obs]
        if missing:
            raise ValueError(f"the observation has no {missing[0]!r} entry (it has {sorted(obs)}); "
                             f"this TransformerQModel reads {sorted(wanted)}")
        return obs

    def image(self, obs: Mapping) -> np.ndarray:
        """The checked uint8 ``[H, W, C]`` image of ``obs``."""
        img = np.asarray(obs[self.image_key])
        if img.dtype != np.uint8 or img.shape != self.image_shape:
            raise ValueError(
                f"this TransformerQModel was trained on uint8 images of shape {self.image_shape} "
                f"({self.image_key!r}), got {img.dtype} {img.shape}; render the camera at the "
                "size it was trained on or retrain it"
            )
        return img

    def instruction(self, obs: Mapping) -> str | None:
        """The instruction entry of ``obs``, if the layout has one."""
        if self.instruction_key is None or self.instruction_key not in obs:
            return None
        value = obs[self.instruction_key]
        return value if isinstance(value, str) and value else None

    # -- many observations ----------------------------------------------------------------
    def vectors(self, observations: Sequence[Mapping], info: DatasetInfo) -> np.ndarray:
        """``[N, D]`` float64: the vector entries of each observation, flattened and concatenated."""
        n = len(observations)
        parts = []
        for k in self.vector_keys:
            shape = info.key(k).shape
            rows = [np.asarray(o[k], np.float64) for o in observations]
            for r in rows:
                if r.shape != shape:
                    raise ValueError(f"this TransformerQModel was trained on {k!r} of shape "
                                     f"{shape}, got {r.shape}")
            parts.append(np.stack(rows).reshape(n, -1) if rows else np.zeros((0, int(np.prod(shape)))))
        return np.concatenate(parts, axis=1) if parts else np.zeros((n, 0))

    def dataset_vectors(self, ds: ValueDataset) -> np.ndarray:
        """``[N, D]`` float64 vector entries of a dataset's samples (column by column)."""
        n = len(ds)
        parts = [ds.obs_array(k).astype(np.float64).reshape(n, -1) for k in self.vector_keys]
        return np.concatenate(parts, axis=1) if parts else np.zeros((n, 0))


class TransformerInputs:
    """Observations, instructions and image features, a mixin of
    :class:`~sva_gym.value.transformer.model.TransformerQModel`.

    It reads the model's ``config``, ``info``, ``norm``, ``instruction``, ``layout`` and
    ``vision`` (the tower, loaded on first use).
    """

    def _vision(self) -> VisionTower:
        """The frozen vision tower (loaded on first use)."""
        if self.vision is None:
            torch = import_torch()
            dtype = torch.bfloat16 if self.config.dtype == "bfloat16" else torch.float32
            self.vision = VisionTower(self.config.vision_path, dtype=dtype, device=self.config.device)
        return self.vision

    def _set_layout(self) -> None:
        """``self.layout`` for ``self.info``: how dict observations are read (``None``: arrays)."""
        cfg = self.config
        if not self.info.is_dict:
            if cfg.vision_path is not None:
                raise DatasetError(
                    f"vision_path= reads the {cfg.image_key!r} image of dict observations; this "
                    "dataset's observations are arrays (search the env wrapped in "
                    "sva_gym.adapters.cameras.CameraObservation for images)"
                )
            self.layout = None
            return
        image_key = cfg.image_key if cfg.vision_path is not None else None
        self.layout = ObsLayout.of(self.info, image_key=image_key, instruction_key=cfg.instruction_key)

    def _raw_features(self, images: np.ndarray, batch: int = 64):
        """``[S, F]`` tower features of ``S`` images, ``batch`` images per tower call."""
        torch = import_torch()
        tower = self._vision()
        return torch.cat([tower.features(images[i:i + batch]) for i in range(0, len(images), batch)])

    def _image_features(self, images: np.ndarray, batch: int = 64):
        """``[S, F]`` normalised tower features of ``S`` uint8 images (see :meth:`_raw_features`)."""
        torch = import_torch()
        f = self._raw_features(images, batch)
        mean = torch.from_numpy(self.norm["image_mean"]).to(f)
        return (f - mean) / float(self.norm["image_scale"])

    def _fit_images(self, ds: ValueDataset):
        """Like :meth:`_state_images` for the training set, whose features also set the image
        normalisation: ``norm["image_mean"]`` (per feature) and ``norm["image_scale"]`` (one
        RMS over all features, so that no near-constant feature is blown up)."""
        idx, first = distinct_states([s.obs for s in ds])
        raw = self._raw_features(np.stack([self.layout.image(ds[i].obs) for i in first]))
        mean = raw.mean(0)
        scale = float((raw - mean).pow(2).mean().sqrt().clamp_min(1e-6))
        self.norm.update(image_mean=mean.cpu().double().numpy(), image_scale=np.array(scale))
        return idx, (raw - mean) / scale

    def _state_images(self, observations: Sequence[Mapping], batch: int = 64):
        """``(state index per observation [N], [S, F] features of each distinct state)``: the
        image of every distinct state encoded once."""
        idx, first = distinct_states(observations)
        images = np.stack([self.layout.image(observations[i]) for i in first])
        return idx, self._image_features(images, batch)

    def _vectors(self, observations: Sequence[Any]) -> np.ndarray:
        """``[N, ...]`` observations for ``<OBS>``: the arrays, or the vector entries of dicts."""
        if self.layout is None:
            return np.asarray(observations, np.float64)
        return self.layout.vectors([self.layout.check(o) for o in observations], self.info)

    def _instruction(self, obs: Any, given: str | None) -> str | None:
        """The instruction of a prompt: ``given``, else the observation's entry, else the default."""
        if given is not None:
            return given
        if self.layout is not None:
            found = self.layout.instruction(obs)
            if found is not None:
                return found
        return self.instruction

    def _dataset_obs(self, ds: ValueDataset) -> np.ndarray:
        """``[N, ...]`` float64 observations of a dataset for ``<OBS>`` (vector entries of dicts)."""
        return ds.obs_array() if self.layout is None else self.layout.dataset_vectors(ds)

    def _sample_instruction(self, s: Any) -> str | None:
        """A sample's instruction: its own, else its observation's instruction entry."""
        if s.instruction or self.layout is None:
            return s.instruction
        return self.layout.instruction(s.obs)


"""The local vision tower of a transformer Q-model: where it is, how images reach it, what it gives.

:class:`VisionTower` loads a Hugging Face vision model from a local directory (never a hub):
a ``CLIPVisionModel`` or ``SiglipVisionModel``, the ``vision_model`` of a full ``CLIPModel``
or ``SiglipModel``, or any ``AutoModel`` whose output has ``pooler_output`` or
``last_hidden_state``. It stays frozen and in eval mode; :meth:`VisionTower.features` maps a
batch of uint8 ``[B, H, W, C]`` images to ``[B, F]`` features under ``no_grad``:

1. to float in ``[0, 1]`` (``/ 255``), channels first; a grey image is repeated to three
   channels and an alpha channel dropped when the tower reads three;
2. resized (bilinear, antialiased) to the square ``config.image_size`` of the tower, when
   its config has one (the whole frame, no crop);
3. normalised by ``image_mean`` / ``image_std`` of the directory's
   ``preprocessor_config.json`` (none when it says ``do_normalize: false``), else of the
   tower's config, else CLIP's (:data:`CLIP_MEAN`, :data:`CLIP_STD`);
4. the tower's ``pooler_output``, or the mean of its ``last_hidden_state`` over tokens
   (over the spatial axes for a convolutional ``[B, C, H, W]`` output).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sva_gym.errors import import_torch
from sva_gym.value.transformer.backbone import import_transformers

if TYPE_CHECKING:
    import torch

__all__ = ["CLIP_MEAN", "CLIP_STD", "VisionTower", "check_vision_path", "image_normalisation"]

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


def check_vision_path(vision_path: str | os.PathLike) -> Path:
    """The resolved directory of a local vision tower, or a FileNotFoundError saying what to pass."""
    path = Path(vision_path).expanduser()
    if not path.is_dir() or not (path / "config.json").is_file():
        raise FileNotFoundError(
            f"no local Hugging Face vision model at {path} (vision_path=; expected a directory "
            "with config.json and the weights, e.g. CLIPVisionModel.save_pretrained(dir)); "
            "hub ids are not fetched"
        )
    return path.resolve()


def image_normalisation(path: Path, config: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(mean, std)`` per channel for the tower at ``path`` (see the module's step 3)."""
    pre = path / "preprocessor_config.json"
    if pre.is_file():
        spec = json.loads(pre.read_text())
        if spec.get("do_normalize") is False:
            return (0.0,), (1.0,)
        if "image_mean" in spec and "image_std" in spec:
            return tuple(map(float, np.atleast_1d(spec["image_mean"]))), tuple(
                map(float, np.atleast_1d(spec["image_std"])))  # fmt: skip
    mean, std = getattr(config, "image_mean", None), getattr(config, "image_std", None)
    if mean is not None and std is not None:
        return tuple(map(float, np.atleast_1d(mean))), tuple(map(float, np.atleast_1d(std)))
    return CLIP_MEAN, CLIP_STD


class VisionTower:
    """A frozen local vision model and its image preprocessing.

    Args:
        vision_path: a local directory (``config.json`` and weights).
        dtype: torch dtype of the weights.
        device: torch device.

    Attributes:
        image_size: the side images are resized to (``None``: fed at their own size).
        num_channels: channels the tower reads.
        calls: forward calls of the tower so far (each a batch of images).
    """

    def __init__(self, vision_path: str | os.PathLike, *, dtype: Any = None, device: str = "cpu"):
        torch = import_torch()
        tf = import_transformers()
        self.path = check_vision_path(vision_path)
        model = tf.AutoModel.from_pretrained(self.path, local_files_only=True,
                                             dtype=dtype or torch.float32)  # fmt: skip
        for name in ("vision_model", "vision_tower"):  # a full CLIP / SigLIP / VLM directory
            inner = getattr(model, name, None)
            if isinstance(inner, torch.nn.Module) and hasattr(inner, "config"):
                model = inner
                break
        model.requires_grad_(False)
        self.model = model.to(device).eval()
        self.device = device
        cfg = model.config
        size = getattr(cfg, "image_size", None)
        self.image_size = int(size if not isinstance(size, (list, tuple)) else size[0]) if size else None
        self.num_channels = int(getattr(cfg, "num_channels", 3))
        mean, std = image_normalisation(self.path, cfg)
        self.mean = torch.tensor(mean, dtype=torch.float32, device=device).view(1, -1, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32, device=device).view(1, -1, 1, 1)
        self.calls = 0

    def preprocess(self, images: np.ndarray) -> torch.Tensor:
        """Float ``[B, C, S, S]`` pixel values of uint8 ``[B, H, W, C]`` images (steps 1-3)."""
        torch = import_torch()
        x = torch.from_numpy(np.ascontiguousarray(images)).to(self.device)
        x = x.permute(0, 3, 1, 2).float().div_(255.0)
        c, want = x.shape[1], self.num_channels
        if c != want:
            if want == 3 and c == 1:
                x = x.expand(-1, 3, -1, -1)
            elif want == 3 and c == 4:
                x = x[:, :3]
            else:
                raise ValueError(f"the vision tower at {self.path} reads {want}-channel images, "
                                 f"got {c} channels")
        s = self.image_size
        if s is not None and tuple(x.shape[2:]) != (s, s):
            x = torch.nn.functional.interpolate(x, size=(s, s), mode="bilinear",
                                                align_corners=False, antialias=True)  # fmt: skip
        return (x - self.mean) / self.std

    def features(self, images: np.ndarray) -> torch.Tensor:
        """``[B, F]`` float32 features of uint8 ``[B, H, W, C]`` images, one tower call (step 4)."""
        torch = import_torch()
        with torch.no_grad():
            x = self.preprocess(images).to(next(self.model.parameters()).dtype)
            self.calls += 1
            out = self.model(pixel_values=x)
            pooled = getattr(out, "pooler_output", None)
            if pooled is None:
                hidden = getattr(out, "last_hidden_state", None)
                if hidden is None:
                    raise ValueError(
                        f"the vision model at {self.path} ({type(self.model).__name__}) returns "
                        "neither pooler_output nor last_hidden_state; pass a vision tower such "
                        "as CLIPVisionModel or SiglipVisionModel"
                    )
                pooled = hidden.mean(dim=(2, 3)) if hidden.ndim == 4 else hidden.mean(dim=1)
            return pooled.reshape(len(images), -1).float()

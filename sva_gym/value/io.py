"""One function that reads any scorer's file: :func:`load_model`."""

from __future__ import annotations

import os
from typing import Any

from sva_gym.value import image, preference, qmodel
from sva_gym.value.base import read_model_file
from sva_gym.value.transformer import storage

__all__ = ["load_model"]


def load_model(path: str | os.PathLike, **kwargs: Any) -> Any:
    """The scorer saved at ``path``: a :class:`~sva_gym.QModel`, a
    :class:`~sva_gym.PreferenceScorer`, a :class:`~sva_gym.TransformerQModel` or an
    :class:`~sva_gym.ImageQModel`, whichever wrote it.

    Args:
        path: a file written by a scorer's ``save``.
        **kwargs: passed to that class's loader (``progress=``; ``model_path=`` for a
            transformer whose backbone moved; ``encoder=`` for an image model over frozen
            features).

    Raises:
        FileNotFoundError: nothing at ``path``.
        DatasetError: not an sva-gym model file, damaged, or of an unknown format version.

    >>> import tempfile, numpy as np, sva_gym
    >>> ds = sva_gym.ValueDataset(sva_gym.Sample(obs=np.zeros(2), action=np.array([a]), target=a,
    ...                                          episode=0) for a in (0.0, 1.0))
    >>> path = sva_gym.QModel(epochs=1, progress=False).fit(ds).save(tempfile.mkdtemp() + "/q.pt")
    >>> type(sva_gym.load_model(path)).__name__
    'QModel'
    """
    from sva_gym.value.transformer.model import TransformerQModel

    loaders = {
        qmodel.FORMAT: qmodel.QModel.from_payload,
        preference.FORMAT: preference.PreferenceScorer.from_payload,
        storage.FORMAT: TransformerQModel.from_payload,
        image.FORMAT: image.ImageQModel.from_payload,
    }
    path, payload = read_model_file(path, "model", tuple(loaders))
    return loaders[payload["format"]](payload, path, **kwargs)

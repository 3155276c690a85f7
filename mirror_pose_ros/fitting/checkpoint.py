"""Checkpoints of a sequence fit (``mirror-pose fit --resume``) in a format that cannot carry
code.

The state is encoded as a tree of dicts, lists, tuples, strings, numbers, None and torch
tensors (numpy arrays as tensors, the few dataclasses of the fit by name) and written with
``torch.save``; it is read with ``torch.load(weights_only=True)``, which refuses anything
else, and decoded against the same short list of dataclasses. A crafted checkpoint in an
output folder is refused, not executed.
"""

import dataclasses
import os
import pickle
from pathlib import Path

import numpy as np
import torch

FORMAT = 'mirror_pose_ros.checkpoint/1'


class CheckpointError(ValueError):
    """A checkpoint that cannot be read (the message names the file)."""


def _dataclasses():
    from mirror_pose_ros.fitting.state import Data
    from mirror_pose_ros.types import BodyParams, FitResult
    return {c.__name__: c for c in (Data, BodyParams, FitResult)}


def encode(obj, _classes=None):
    """``obj`` as a tree torch.load(weights_only=True) reads back."""
    classes = _classes or _dataclasses()
    if obj is None or isinstance(obj, (bool, int, float, str, torch.Tensor)):
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError('checkpoint: object arrays are not stored')
        return {'__ndarray__': torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if dataclasses.is_dataclass(obj) and type(obj).__name__ in classes:
        return {'__dataclass__': type(obj).__name__, 'fields': {
            f.name: encode(getattr(obj, f.name), classes) for f in dataclasses.fields(obj)}}
    if isinstance(obj, dict):
        if any(k in obj for k in ('__ndarray__', '__dataclass__')):
            raise TypeError('checkpoint: reserved key in a dict')
        return {k: encode(v, classes) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(encode(v, classes) for v in obj)
    raise TypeError(f'checkpoint: cannot store a {type(obj).__name__}')


def decode(tree, _classes=None):
    """The object :func:`encode` was given."""
    classes = _classes or _dataclasses()
    if isinstance(tree, dict):
        if '__ndarray__' in tree:
            return tree['__ndarray__'].numpy()
        if '__dataclass__' in tree:
            cls = classes.get(tree['__dataclass__'])
            if cls is None:
                raise CheckpointError(f'unknown record {tree["__dataclass__"]!r}')
            return cls(**{k: decode(v, classes) for k, v in tree['fields'].items()})
        return {k: decode(v, classes) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return type(tree)(decode(v, classes) for v in tree)
    return tree


def save(path, obj):
    """Write ``obj`` through a temporary file, then rename: an interrupt while writing
    (Ctrl-C) removes the half-written file and leaves the previous checkpoint whole."""
    path = Path(path)
    tmp = Path(str(path) + '.tmp')
    try:
        torch.save({'format': FORMAT, 'state': encode(obj)}, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def load(path):
    """The object saved in ``path``. Raises CheckpointError (one line, naming the file) for
    a corrupt, foreign or crafted file."""
    try:
        saved = torch.load(path, weights_only=True)
    except (pickle.UnpicklingError, EOFError, RuntimeError, ValueError, TypeError,
            AttributeError, KeyError, IndexError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f'{path}: unreadable checkpoint ({reason[:200]}); delete it '
                              'or run without --resume') from exc
    if not isinstance(saved, dict) or saved.get('format') != FORMAT:
        raise CheckpointError(f'{path}: not a checkpoint of this version; delete it or run '
                              'without --resume')
    try:
        return decode(saved['state'])
    except (TypeError, KeyError) as exc:
        raise CheckpointError(f'{path}: malformed checkpoint ({exc}); delete it or run '
                              'without --resume') from exc

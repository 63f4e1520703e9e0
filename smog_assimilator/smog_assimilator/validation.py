"""The input checks shared by the BLUE's entry points (blue.py, sequential.py) and the
counterfactual groups: 1-D, of the right length, finite readings, indices in range."""

from __future__ import annotations

import numpy as np


def _as_float_vector(name, value, size=None):
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f'{name} must be 1-D, got shape {arr.shape}')
    if size is not None and arr.shape[0] != size:
        raise ValueError(f'{name} must have length {size}, got {arr.shape[0]}')
    if not np.isfinite(arr).all():
        raise ValueError(f'{name} contains NaN or inf')
    return arr


def _as_index_vector(name, value, upper):
    arr = np.asarray(value)
    if arr.size == 0:
        return np.zeros(0, dtype=np.intp)
    if arr.ndim != 1:
        raise ValueError(f'{name} must be 1-D, got shape {arr.shape}')
    if arr.dtype.kind not in 'iu':
        raise ValueError(f'{name} must hold integers, got dtype {arr.dtype}')
    if arr.min() < 0 or arr.max() >= upper:
        raise ValueError(f'{name} out of range [0, {upper}): min {arr.min()}, max {arr.max()}')
    return arr.astype(np.intp, copy=False)

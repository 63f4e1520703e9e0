"""Point sensor model: what a hovering drone reads in its cell (paper V.A: v0 negligible)."""
from __future__ import annotations

import math

import numpy as np

__all__ = ['Sensor', 'drone_sensor_seeds']


class Sensor:
    """Reading = x^t at the cell + N(0, noise_std^2), clipped at 0 ppm.

    noise_std (ppm) defaults to 0 as in the paper; BLUE's observation variance is v0 =
    noise_std ** 2. The noise stream is deterministic for a seed (int, SeedSequence,
    Generator); give each drone its own seed (e.g. SeedSequence(seed).spawn(N)) so that a
    drone node and the in-process env draw the same numbers as long as each drone reads
    its cells in the same order.
    """

    def __init__(self, truth, noise_std: float = 0.0, seed=None):
        t = np.array(truth, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(t)) or np.any(t < 0):
            raise ValueError('truth must be finite and >= 0 ppm')
        if not (math.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f'noise_std must be finite and >= 0 ppm, got {noise_std!r}')
        t.setflags(write=False)
        self.truth = t
        self.noise_std = float(noise_std)
        self._rng = np.random.default_rng(seed)

    @property
    def v0(self) -> float:
        return self.noise_std ** 2

    def read(self, cells) -> np.ndarray | float:
        """Readings (ppm) at cell indices (scalar -> float, array -> array)."""
        c = np.asarray(cells)
        if c.size and (c.dtype == bool or not np.issubdtype(c.dtype, np.integer)):
            raise TypeError(f'cells must be integer indices, got {cells!r}')
        if np.any((c < 0) | (c >= self.truth.size)):
            raise ValueError(f'cell index out of range [0, {self.truth.size}): {cells!r}')
        y = self.truth[c.astype(np.int64)]
        if self.noise_std > 0:
            # Noise is drawn only when there is noise, so the noiseless default consumes no
            # random numbers and cannot desynchronise anything sharing the seed.
            y = np.maximum(y + self.noise_std * self._rng.standard_normal(y.shape), 0.0)
        return float(y) if np.ndim(y) == 0 else np.array(y)


def drone_sensor_seeds(seed: int, n_drones: int, episode: int = 0, stream=None) -> list:
    """One independent noise stream per drone and episode of a mission: drone i of the
    in-process env and the node flying drone i draw the same numbers. stream: the seed the
    episodes count from (the env's last reset seed; a mission over ROS counts from its own
    seed, the default), so episodes reset with seeds of their own draw noise of their own."""
    stream = seed if stream is None else stream
    return np.random.SeedSequence([seed, 0x5E05, stream, episode]).spawn(n_drones)

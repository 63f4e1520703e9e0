"""Team reward and credit assignment (paper sec. III reward function and MARL learning design,
sec. V.A baselines). Equation numbers are the paper's: eq. 5 = eq:rt_team,
eq. 6 = eq:diff_reward_c, eq. 10 = eq:reward_gt, eq. 11 = eq:reward_dif.

Conventions, where the paper is loose:
- A drone is *active* while it still flies; a finished (landed) drone gets reward 0 and does
  not count in N, nor in the mean / max / min of eq. 6, nor in the sum of eq. 11. With the
  active mask the contributions of the active drones still sum to 1, so the split always
  hands out exactly the team reward R (nothing is lost to landed drones).
- The counterfactual rewards r_minus[i] = r(s_t, a^{-u_i}) are team rewards computed the same
  way as R (same bias) with drone i's newest observation(s) removed; see
  `smog_assimilator.blue.BlueResult.counterfactual_means`.
- Ties: eq. 6 divides by max - min and eq. 11 by a sum. When that denominator is rounding
  noise (|.| <= rtol * the scale of the rewards) the split falls back to equal shares 1/N
  instead of amplifying the noise into contributions of order N.
"""

from __future__ import annotations

import math

import numpy as np

from smog_common.mission import BIAS_MODES

__all__ = ['BIASES', 'team_reward', 'team_reward_from_means', 'equal_split',
           'difference_contributions', 'difference_rewards', 'gt_team_reward',
           'gt_difference_contributions', 'gt_difference_rewards']

# The background's error sign: one list for the background generator and the reward.
BIASES = BIAS_MODES


def _sign(bias) -> float:
    if bias not in BIASES:
        raise ValueError(f'bias must be one of {BIASES}, got {bias!r}')
    return -1.0 if bias == 'under' else 1.0


def _finite_array(name, value, ndim=None):
    arr = np.asarray(value, dtype=float)
    if ndim is not None and arr.ndim not in ndim:
        raise ValueError(f'{name} must have {" or ".join(map(str, ndim))} dimension(s), '
                         f'got shape {arr.shape}')
    if not np.isfinite(arr).all():
        raise ValueError(f'{name} contains NaN or inf')
    return arr


def _scalar(name, value) -> float:
    if isinstance(value, bool) or np.ndim(value) != 0:
        raise ValueError(f'{name} must be a real scalar, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return value


def _active_mask(active, size=None) -> np.ndarray:
    """Bool mask from a bool/0-1 array, or an int N meaning N drones all active."""
    if isinstance(active, (int, np.integer)) and not isinstance(active, bool):
        if active < 0:
            raise ValueError(f'number of drones must be >= 0, got {active}')
        mask = np.ones(int(active), dtype=bool)
    else:
        arr = np.asarray(active)
        if arr.ndim != 1:
            raise ValueError(f'active must be a 1-D mask, got shape {arr.shape}')
        if arr.dtype != bool:
            if arr.size and not np.isin(arr, (0, 1)).all():
                raise ValueError('active must be a boolean mask (or 0/1)')
            arr = arr.astype(bool)
        mask = arr
    if size is not None and mask.shape[0] != size:
        raise ValueError(f'active has {mask.shape[0]} entries for {size} drones')
    return mask


# ---------------------------------------------------------------------------- team reward
def team_reward(x_a_prev, x_a, bias: str = 'over'):
    """Team reward R_t = mean(x_a_{t-1} - x_a_t) (paper eq. 5).

    bias: the background's error sign. 'over' (default, the paper's case): overestimating
    simulations, so a decrease of the analysis is progress. 'under': the negation (the
    paper's stated adaptation). 'none': the paper gives no rule for an unbiased background;
    we keep eq. 5 as written (same as 'over') so results stay comparable with the paper.
    Note that for an unbiased background this reward has zero expected value for a good
    correction and is not a measure of progress; say so wherever it is reported.

    x_a_prev: (n,). x_a: (n,) or (G, n) (e.g. counterfactual analyses), giving a float or (G,).
    """
    sign = _sign(bias)
    prev = _finite_array('x_a_prev', x_a_prev, ndim=(1,))
    now = _finite_array('x_a', x_a, ndim=(1, 2))
    if now.shape[-1] != prev.shape[0]:
        raise ValueError(f'x_a has {now.shape[-1]} cells, x_a_prev has {prev.shape[0]}')
    if prev.shape[0] == 0:
        raise ValueError('empty maps')
    r = sign * (prev - now).mean(axis=-1)
    return float(r) if now.ndim == 1 else r


def team_reward_from_means(mean_prev, mean_now, bias: str = 'over'):
    """eq. 5 from map means (the mean is linear): sign * (mean_prev - mean_now).
    mean_now may be an array (e.g. BlueResult.counterfactual_means)."""
    sign = _sign(bias)
    prev = _scalar('mean_prev', mean_prev)
    now = _finite_array('mean_now', mean_now, ndim=(0, 1))
    r = sign * (prev - now)
    return float(r) if r.ndim == 0 else r


# ---------------------------------------------------------------------------- equal split
def equal_split(R, active) -> np.ndarray:
    """Equal split of the team reward (paper sec. III.D, first strategy).

    Each active drone gets R / N_active, a finished drone 0. We divide by the number of
    *active* drones (not the fleet size N) so the shares sum to R: the paper's "equal split
    ... except the drones that have completed, which receive a zero reward" does not say
    which, and dividing by N would silently shrink the reward as drones land. With no
    active drone everyone gets 0.

    active: bool mask (N,), or an int N for N drones all active.
    """
    R = _scalar('R', R)
    mask = _active_mask(active)
    out = np.zeros(mask.shape[0])
    if mask.any():
        out[mask] = R / mask.sum()
    return out


# ----------------------------------------------------------------------- difference rewards
def _counterfactuals(r_minus, active):
    r = np.asarray(r_minus, dtype=float)
    if r.ndim != 1:
        raise ValueError(f'r_minus must be 1-D (one value per drone), got shape {r.shape}')
    mask = np.ones(r.shape[0], dtype=bool) if active is None else _active_mask(active, r.shape[0])
    # Values of finished drones are ignored (they may be NaN: nothing was removed).
    if not np.isfinite(r[mask]).all():
        raise ValueError('r_minus contains NaN or inf for an active drone')
    return r, mask


def difference_contributions(R, r_minus, gamma: float | None = None, active=None,
                             rtol: float = 1e-9, bounded: bool = False) -> np.ndarray:
    """Contributions c_i of paper eq. 6:

        c_i = 1/N - (1/gamma) (r_minus_i - mean(r_minus)) / (max(r_minus) - min(r_minus)),

    over the N active drones (finished ones get 0 and are left out of N, mean, max, min).
    gamma defaults to 1/N (paper Table I), i.e. the deviation term is scaled by N. The c_i
    sum to 1 (deviations from the mean sum to 0), but need not lie in [0, 1]: a drone whose
    removal hurts most (smallest r_minus) gets more than 1/N, possibly more than 1, and
    others can get negative shares. N = 1 gives c = 1; max == min (to rtol * max(|R|,
    max|r_minus|), i.e. rounding) gives equal shares 1/N.

    Read literally with gamma = 1/N, eq. 6 scales deviations by N: for 3 drones the drone
    whose removal costs least gets c in [-5/3, -2/3], paid with the opposite sign of R every
    slot. bounded=True is the reading in which gamma damps the deviation instead,
    c_i = 1/N - gamma (r_minus_i - mean) / spread: with gamma = 1/N every c_i lies in
    (0, 2/N) (|deviation| / spread < 1), still summing to 1.
    """
    R = _scalar('R', R)
    r, mask = _counterfactuals(r_minus, active)
    c = np.zeros(r.shape[0])
    n_active = int(mask.sum())
    if n_active == 0:
        return c
    if gamma is None:
        gamma = 1.0 / n_active
    gamma = _scalar('gamma', gamma)
    if gamma <= 0:
        raise ValueError(f'gamma must be > 0, got {gamma}')
    ra = r[mask]
    spread = ra.max() - ra.min()
    if n_active == 1 or spread <= rtol * max(abs(R), np.abs(ra).max()):
        c[mask] = 1.0 / n_active
    else:
        scale = gamma if bounded else 1.0 / gamma
        c[mask] = 1.0 / n_active - scale * (ra - ra.mean()) / spread
    return c


def difference_rewards(R, r_minus, gamma: float | None = None, active=None,
                       rtol: float = 1e-9, bounded: bool = False) -> np.ndarray:
    """Per-drone rewards r_i = R c_i with c from paper eq. 6 (`difference_contributions`)."""
    return _scalar('R', R) * difference_contributions(R, r_minus, gamma, active, rtol, bounded)


# ------------------------------------------------------------------ ground-truth baselines
def gt_team_reward(truth, x_a, x_b):
    """Ground-truth team reward R_t = 1 - MAE(truth, x_a) / MAE(truth, x_b) (paper eq. 10).

    Unrealistic by design (needs the truth everywhere): a baseline showing what the DA
    reward gives up. x_a: (n,) or (G, n). Raises if x_b == truth (the ratio is undefined).
    """
    truth = _finite_array('truth', truth, ndim=(1,))
    x_a = _finite_array('x_a', x_a, ndim=(1, 2))
    x_b = _finite_array('x_b', x_b, ndim=(1,))
    if truth.shape[0] == 0:
        raise ValueError('empty maps')
    if x_b.shape != truth.shape or x_a.shape[-1] != truth.shape[0]:
        raise ValueError(f'shapes differ: truth {truth.shape}, x_a {x_a.shape}, x_b {x_b.shape}')
    mae_b = np.abs(truth - x_b).mean()
    if mae_b == 0:
        raise ValueError('MAE(truth, x_b) is 0: the GT reward (eq. 10) is undefined for a '
                         'perfect background')
    r = 1.0 - np.abs(truth - x_a).mean(axis=-1) / mae_b
    return float(r) if x_a.ndim == 1 else r


def gt_difference_contributions(r_minus, active=None, rtol: float = 1e-9) -> np.ndarray:
    """Contributions of paper eq. 11: c_i = (1/(N-1)) (1 - r_minus_i / sum_j r_minus_j).

    Over the N active drones (finished ones get 0). The c_i sum to 1. N = 1 gives c = 1;
    a sum that is 0 to rounding (|sum| <= rtol * max|r_minus|, which includes all zero)
    gives equal shares 1/N instead of a division by zero.
    """
    r, mask = _counterfactuals(r_minus, active)
    c = np.zeros(r.shape[0])
    n_active = int(mask.sum())
    if n_active == 0:
        return c
    ra = r[mask]
    total = ra.sum()
    if n_active == 1:
        c[mask] = 1.0
    elif abs(total) <= rtol * np.abs(ra).max() or total == 0:
        c[mask] = 1.0 / n_active
    else:
        c[mask] = (1.0 - ra / total) / (n_active - 1)
    return c


def gt_difference_rewards(R, r_minus, active=None, rtol: float = 1e-9) -> np.ndarray:
    """Per-drone GT rewards r_i = R c_i with c from paper eq. 11."""
    return _scalar('R', R) * gt_difference_contributions(r_minus, active, rtol)

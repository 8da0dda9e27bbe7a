"""Input validation, per-dimension standardisation and padding of variable-length sequences."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from balero.learn.statistics import SequenceData, make_sequence_data


MAX_ABS_VALUE = 1e150
"""Largest |value| accepted, in recorded units and once standardised. Its square (1e300), and a sum of up to 1e8
such squares, stay finite in float64, so the sufficient statistics and the bound cannot overflow to inf/NaN."""

MAX_SAMPLE_VALUES = 200_000_000
"""Largest n_samples * n_timesteps * obs_dim that ``sample`` may allocate (1.6 GB of float64)."""


class Standardisation(NamedTuple):
    """Per-dimension affine map: standardised = (v - mean) / scale.

    Attributes:
        mean: (V,) mean over all time steps of all sequences.
        scale: (V,) standard deviation; 1 for a constant dimension (a standard deviation below 1e-12 of that
            dimension's own largest |value|), so it maps to 0, not NaN.
    """

    mean: np.ndarray
    scale: np.ndarray


def validate_sequences(sequences, obs_dim: int | None = None, min_length: int = 2) -> list[np.ndarray]:
    """Check and convert training or test sequences.

    Args:
        sequences: a list of (n_timesteps_i, obs_dim) arrays, or one (n_sequences, n_timesteps, obs_dim) array.
        obs_dim: the expected number of columns (None: taken from the first sequence).
        min_length: the minimum number of time steps.

    Returns:
        A list of float64 (n_timesteps_i, obs_dim) arrays.

    Raises:
        ValueError: naming the offending sequence and the problem.
    """
    if isinstance(sequences, np.ndarray):
        if sequences.ndim != 3:
            raise ValueError(
                "sequences must be a list of (n_timesteps, obs_dim) arrays or a (n_sequences, n_timesteps, obs_dim) "
                f"array; got a {sequences.ndim}-D array of shape {sequences.shape}"
            )
        sequences = list(sequences)
    elif isinstance(sequences, (str, bytes)) or not hasattr(sequences, "__len__"):
        raise ValueError(f"sequences must be a list of (n_timesteps, obs_dim) arrays, got {type(sequences).__name__}")
    if len(sequences) == 0:
        raise ValueError("sequences is empty: expected at least one (n_timesteps, obs_dim) array")
    out = []
    for i, seq in enumerate(sequences):
        try:
            arr = np.asarray(seq, dtype=float)
        except (TypeError, ValueError) as err:
            raise ValueError(f"sequence {i} cannot be converted to a float array: {err}") from None
        if arr.ndim != 2:
            raise ValueError(
                f"sequence {i} has {arr.ndim} dimension(s) (shape {arr.shape}), expected (n_timesteps, obs_dim)"
            )
        if obs_dim is None:
            obs_dim = arr.shape[1]
            if obs_dim < 1:
                raise ValueError(f"sequence {i} has 0 columns, expected at least 1")
        if arr.shape[1] != obs_dim:
            raise ValueError(f"sequence {i} has {arr.shape[1]} columns, expected {obs_dim}")
        if arr.shape[0] < min_length:
            raise ValueError(f"sequence {i} has {arr.shape[0]} time step(s), expected at least {min_length}")
        if not np.all(np.isfinite(arr)):
            bad = np.argwhere(~np.isfinite(arr))[0]
            raise ValueError(f"sequence {i} contains NaN or inf (first at time step {bad[0]}, column {bad[1]})")
        _check_magnitude(arr, i, "")
        out.append(arr)
    return out


def _check_magnitude(arr: np.ndarray, index: int, what: str) -> None:
    """Refuse values whose squares would overflow float64 (see ``MAX_ABS_VALUE``), naming sequence and column."""
    big = ~(np.abs(arr) <= MAX_ABS_VALUE)
    if big.any():
        t, c = np.argwhere(big)[0]
        raise ValueError(f"sequence {index} has a value too large for the learner{what}: {arr[t, c]:.3g} at time "
                         f"step {t}, column {c} (|values| must be <= {MAX_ABS_VALUE:.0e}, so that their squares "
                         "stay finite); rescale the data, e.g. give it in other units")


def check_sample_request(n_samples: int, n_timesteps: int, obs_dim: int) -> None:
    """Refuse a ``sample`` call whose output, (n_samples, n_timesteps, obs_dim) float64, exceeds MAX_SAMPLE_VALUES.

    Raises:
        ValueError: naming the sizes asked for.
    """
    size = int(n_samples) * int(n_timesteps) * int(obs_dim)
    if size > MAX_SAMPLE_VALUES:
        raise ValueError(f"n_samples={n_samples} x n_timesteps={n_timesteps} x obs_dim={obs_dim} = {size:.3g} values "
                         f"asked for; at most {MAX_SAMPLE_VALUES:.0e} per call (draw in smaller batches)")


def fit_standardisation(sequences: list[np.ndarray]) -> Standardisation:
    """Per-dimension mean and standard deviation over all time steps of all sequences.

    Whether a dimension is constant is decided per dimension, relative to its own magnitude: one column of large
    offsets (timestamps in microseconds, mean 1e15) must not switch off the scaling of the others.

    Args:
        sequences: validated (n_timesteps_i, V) arrays (``validate_sequences``).

    Returns:
        The Standardisation, mean and scale of shape (V,).
    """
    stacked = np.concatenate(sequences, axis=0)
    mean = stacked.mean(axis=0)
    scale = stacked.std(axis=0)
    magnitude = np.abs(stacked).max(axis=0)
    scale = np.where(scale > 1e-12 * magnitude, scale, 1.0)  # also 1.0 for an all-zero column (0 > 0 is False)
    return Standardisation(mean=mean, scale=scale)


def pack_sequences(sequences: list[np.ndarray], standardisation: Standardisation) -> tuple[SequenceData, np.ndarray]:
    """Standardise, sort canonically (longest first, ties by content), pad with zeros and go time-major.

    The canonical order makes a fit independent of the order in which the sequences are given.

    Returns:
        (data, order): ``data`` holds sequence ``order[j]`` of the input at position j.
    """
    lengths = np.array([len(s) for s in sequences], dtype=np.int64)
    ties = np.array([np.concatenate([s.mean(axis=0), s[0]]) for s in sequences])  # (N, 2V) tie-breakers
    order = np.lexsort(tuple(ties.T[::-1]) + (-lengths,))
    T, N, V = int(lengths.max()), len(sequences), sequences[0].shape[1]
    v = np.zeros((T, N, V))
    for j, i in enumerate(order):
        v[: lengths[i], j] = standardised(sequences[i], int(i), standardisation)
    return make_sequence_data(v, lengths[order]), order


def standardised(sequence: np.ndarray, index: int, standardisation: Standardisation) -> np.ndarray:
    """One sequence in standardised units; refuses values that overflow there, naming sequence, step and column."""
    with np.errstate(over="ignore"):  # an overflow becomes inf, refused just below
        z = (sequence - standardisation.mean) / standardisation.scale
    _check_magnitude(z, index, " once standardised with the fitted mean and scale")
    return z

"""The formation: offsets and pinning of the robots, and their local formation errors (eq. 3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.graph import Array, pinned_laplacian


@dataclass(frozen=True)
class Formation:
    """Robot `i` should sit at `reference + offsets[i]`; `pinning[i] = 1` if it sees the reference."""

    offsets: tuple[tuple[float, float], ...]
    pinning: tuple[float, ...]
    comm_range: float

    def __post_init__(self) -> None:
        if len(self.offsets) != len(self.pinning) or len(self.offsets) < 1:
            raise ValueError("a formation needs one offset and one pinning flag per robot")

    @property
    def size(self) -> int:
        return len(self.offsets)

    @property
    def offset_array(self) -> Array:
        return np.asarray(self.offsets, dtype=float)

    @property
    def pinning_array(self) -> Array:
        return np.asarray(self.pinning, dtype=float)


def local_errors(
    q: Array, p: Array, offsets: Array, adjacency: Array, pinning: Array, q0: Array, p0: Array
) -> Array:
    """Local errors `e_i = sum_j a_ij (xb_i - xb_j) + b_i (xb_i - x0)`, rows `(e_qx, e_qy, e_px, e_py)`.

    `xb_i = [q_i - offset_i; p_i]` and `x0 = [q0; p0]`; `pinning` must already include isolated robots.
    """
    stacked = np.concatenate([q - offsets, p], axis=1)
    reference = np.concatenate([q0, p0])
    return pinned_laplacian(adjacency, pinning) @ stacked - pinning[:, None] * reference  # np.outer's products

"""Datagram duplication, beyond the paper: each datagram the loss models let through is
delivered a second time with probability p, after a delay of its own.

Sans-IO: a decision is one uniform from the caller (duplicated when u < p), whatever p is.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Duplication"]


class Duplication:
    """Duplicate with probability ``p`` in [0, 1] (1: every delivered datagram twice)."""

    def __init__(self, p: float) -> None:
        try:
            pf = float(p)
        except (TypeError, ValueError):
            raise ValueError(f"duplication probability must be a number, got {p!r}") from None
        if not math.isfinite(pf) or not 0.0 <= pf <= 1.0:
            raise ValueError(f"duplication probability must be in [0, 1], got {p!r}")
        self.p: float = pf

    def copies(self, u: np.ndarray) -> np.ndarray:
        """Vectorised decisions for uniforms ``u`` in [0, 1): True where duplicated."""
        return np.asarray(u) < self.p

    def __repr__(self) -> str:
        return f"Duplication(p={self.p!r})"

"""The feedback iteration's settings (Eqn 2.17-2.18): when the switch K closes."""

from __future__ import annotations

import dataclasses
import math

from core.errors import InputError
from core.settings import setting


@dataclasses.dataclass(frozen=True)
class LoopSettings:
    """Settings ``loop.*`` of the recursive planning process.

    K closes when Q = |w·u_k + j·v_k| < q_tol (Eqn 2.18; the paper's set point is 0.025), or
    after ``max_iter`` feedback iterations.
    """

    q_tol: float = setting(0.025, "", "Q tolerance: the switch K closes when Q < q_tol")
    w: float = setting(1.0, "mm", "weight w of the hole fraction u_k against v_k (mm) in Q")
    max_iter: int = setting(10, "", "k_max: most feedback iterations after V0's scan")

    def __post_init__(self):
        if not (math.isfinite(self.q_tol) and self.q_tol > 0):
            raise InputError(f"loop.q_tol must be a positive number (got {self.q_tol!r})")
        if not (math.isfinite(self.w) and self.w >= 0):
            raise InputError(f"loop.w must be zero or positive (got {self.w!r})")
        if not (isinstance(self.max_iter, int) and 0 <= self.max_iter <= 100):
            raise InputError(f"loop.max_iter must be a whole number 0-100 (got {self.max_iter!r})")

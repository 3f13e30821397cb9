"""Exact floating-point sums that merge in any order (Shewchuk's non-overlapping partials, as ``math.fsum``).

A sharded evaluation (:mod:`prosim.eval.distributed`) adds the same terms as a single process, but in another
grouping: rank ``r`` sums its chunks, then the ranks' sums are added. Plain float addition is not associative,
so the last bits would depend on the number of ranks. :class:`ExactSum` keeps the *exact* sum of its terms as a
short list of non-overlapping floats; :meth:`ExactSum.value` rounds it once (``math.fsum``). The value is then
a function of the multiset of terms only: identical for one process and for any sharding, bit for bit.

>>> a, b = ExactSum(), ExactSum()
>>> for x in (1e16, 1.0, -1e16):
...     a.add(x)
>>> b.add(1.0)
>>> a.merge(b)
>>> a.value()
2.0
"""

from __future__ import annotations

import math
from collections.abc import Iterable


class ExactSum:
    """The exact sum of the floats added (finite terms; see the module doc)."""

    __slots__ = ("_partials", "_special")

    def __init__(self, partials: Iterable[float] = ()) -> None:
        self._partials: list[float] = []
        self._special = 0.0  # the sum of non-finite terms (inf / NaN), kept apart as fsum would
        for x in partials:
            self.add(x)

    def add(self, x: float) -> None:
        """Add one term (exactly: the partials still sum to the exact total)."""
        x = float(x)
        if not math.isfinite(x):
            self._special += x
            return
        i = 0
        partials = self._partials
        for y in partials:
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo:
                partials[i] = lo
                i += 1
            x = hi
        partials[i:] = [x]

    def merge(self, other: ExactSum) -> None:
        """Add every term of ``other`` (the result is exact, so merging order does not matter)."""
        for x in list(other._partials):
            self.add(x)
        self._special += other._special

    def value(self) -> float:
        """The exact sum rounded once to the nearest float."""
        total = math.fsum(self._partials)
        return total + self._special if self._special else total

    def partials(self) -> list[float]:
        """The non-overlapping floats whose exact sum is the total (JSON-ready; :class:`ExactSum` rebuilds it)."""
        return list(self._partials) + ([self._special] if self._special else [])

    def __repr__(self) -> str:
        return f"ExactSum({self.value()!r})"


__all__ = ["ExactSum"]

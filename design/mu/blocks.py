"""Loop blocks: which loops share one multivariable controller block.

Loop ``i`` is output ``i`` of the paired plant with its paired input. A block design partitions
the loops ``0..p-1`` into groups; ``Gtilde`` is then the block-diagonal part of ``G`` (group
``k``'s rows and columns) and ``Htilde`` is block diagonal with a full ``r_k x r_k`` block per
group, so the structured singular value is taken over full complex blocks of the group sizes
(one repeated complex scalar per loop when every group is a single loop: the SISO case).

Groups need not be contiguous: mu is invariant under a simultaneous permutation of rows and
columns, so matrices are reordered to :attr:`LoopBlocks.order` (the groups concatenated)
before a bound is computed on the contiguous structure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from design.mu.structure import Structure


class BlocksError(ValueError):
    """A loop-block partition was rejected; the message names the offending group."""


@dataclass(frozen=True)
class LoopBlocks:
    """A partition of the loops ``0..p-1`` into ordered groups (0-based loop indices)."""

    groups: tuple[tuple[int, ...], ...]

    def __post_init__(self):
        groups = tuple(tuple(int(i) for i in g) for g in self.groups)
        object.__setattr__(self, "groups", groups)
        if not groups or any(not g for g in groups):
            raise BlocksError(f"blocks: every block needs at least one loop, got {[list(g) for g in groups]}")
        flat = [i for g in groups for i in g]
        if sorted(flat) != list(range(len(flat))):
            raise BlocksError(f"blocks: must partition the loops 0..{len(flat) - 1} (each loop in exactly one block), "
                              f"got {[list(g) for g in groups]}")

    @classmethod
    def singletons(cls, p: int) -> "LoopBlocks":
        """One SISO loop per block (the independent SISO design)."""
        return cls(tuple((i,) for i in range(p)))

    @classmethod
    def parse(cls, text: str, p: int) -> "LoopBlocks":
        """``"1,2;3"``: 1-based loop numbers, ``,`` inside a block, ``;`` between blocks."""
        try:
            groups = tuple(tuple(int(v) - 1 for v in part.split(",")) for part in text.split(";"))
        except ValueError:
            raise BlocksError(f"blocks: expected 1-based loop numbers like '1,2;3', got {text!r}") from None
        blocks = cls(groups)
        if blocks.p != p:
            raise BlocksError(f"blocks: the plant has {p} loops, {text!r} names {blocks.p}")
        return blocks

    @property
    def p(self) -> int:
        return sum(len(g) for g in self.groups)

    @property
    def sizes(self) -> tuple[int, ...]:
        return tuple(len(g) for g in self.groups)

    @property
    def order(self) -> list[int]:
        """The loops in block order (the groups concatenated)."""
        return [i for g in self.groups for i in g]

    @property
    def is_diagonal(self) -> bool:
        return all(len(g) == 1 for g in self.groups)

    def structure(self) -> Structure:
        """The structure of ``Htilde`` in :attr:`order`: scalars (SISO) or full blocks."""
        return Structure.diagonal(self.p) if self.is_diagonal else Structure.full_blocks(self.sizes)

    def contiguous(self, M: np.ndarray) -> np.ndarray:
        """``M`` (a ``(p, p)`` matrix or a ``(K, p, p)`` stack) with rows and columns in :attr:`order`."""
        idx = self.order
        if idx == list(range(self.p)):
            return M
        return M[..., idx, :][..., :, idx]

    def without(self, k: int) -> tuple[list[int], "LoopBlocks"]:
        """The loops of every block but ``k`` (in :attr:`order`), and their partition renumbered."""
        keep = [i for j, g in enumerate(self.groups) if j != k for i in g]
        position = {loop: n for n, loop in enumerate(keep)}
        rest = tuple(tuple(position[i] for i in g) for j, g in enumerate(self.groups) if j != k)
        return keep, LoopBlocks(rest)

    def response(self, elements, w: np.ndarray) -> np.ndarray:
        """``Gtilde`` at each frequency: ``(len(w), p, p)``, block ``k`` from ``elements[k]``."""
        if len(elements) != len(self.groups):
            raise BlocksError(f"blocks: {len(self.groups)} blocks but {len(elements)} elements")
        out = np.zeros((len(w), self.p, self.p), dtype=complex)
        for g, e in zip(self.groups, elements):
            out[:, np.array(g)[:, None], np.array(g)[None, :]] = e.response(w)
        return out

    def as_list(self) -> list[list[int]]:
        """JSON form: 0-based loop indices per block."""
        return [list(g) for g in self.groups]

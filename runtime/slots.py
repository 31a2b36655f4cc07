"""A loaded controller's place in the runtime: which inputs and outputs it binds, which of its
outputs depend on which inputs, and the groups of outputs that must switch together.

A deployment's slot is built where it arrives (Zenoh's thread, a drill's submitter), never on
the running cycle thread: :func:`dependency` is a graph search over the sparsity pattern of the
controller's matrices, linear in their size, but a 1000-state file still has a million entries
to look at.
"""

from __future__ import annotations

import copy

import numpy as np

from protocol.coefficients import CoefficientSet
from runtime.io_map import RuntimeIo
from runtime.kernel import ControllerKernel


class ControllerSlot:
    """One loaded controller and its place in the runtime's I/O."""

    def __init__(self, uid: int, name: str, coeffs: CoefficientSet, kernel: ControllerKernel, io: RuntimeIo,
                 document: bytes | None = None):
        """``document``: the file's bytes as deployed, kept for whoever persists the runtime's
        state (None: a controller given at start, which its caller has on disk)."""
        self.uid, self.name, self.coeffs, self.kernel = uid, name, coeffs, kernel
        self.document = document
        self.in_idx = np.array([io.input_index(b.signal) for b in coeffs.inputs], dtype=np.intp)
        self.out_idx = np.array([io.output_index(b.signal) for b in coeffs.outputs], dtype=np.intp)
        self.dep = dependency(coeffs)  # m_c x p_c
        self.groups = groups(self.dep, coeffs)  # lists of local output indices
        # Where the slot's inputs (outputs) are one ascending run of the runtime's, a slice of
        # them is its vector: a view costs a third of a gather (None: gathered by index).
        self.in_run, self.out_run = _run(self.in_idx), _run(self.out_idx)
        self.y = np.zeros(len(self.in_idx))
        self.r = np.zeros(len(self.in_idx))
        self.target = np.zeros(len(self.out_idx))
        self.poisoned = np.zeros(len(self.out_idx), dtype=bool)
        self.raw = np.zeros(len(self.out_idx))
        self.bad_local = np.zeros(len(self.in_idx), dtype=bool)
        self.repaired = False  # this cycle's repair restarted a state
        self.row = {int(j): local for local, j in enumerate(self.out_idx)}  # global loop -> local
        # The dependency pattern as runtime (input, loop) pairs, and its pairs by local output.
        out_local, in_local = np.nonzero(self.dep)
        self.pair_in, self.pair_out = self.in_idx[in_local], self.out_idx[out_local]
        self.pair_local = out_local

    def renumbered(self, uid: int) -> ControllerSlot:
        """This slot under a new ``uid`` (a controller reinstated by a rollback drives its loops
        as a new source, so it is aligned), its per-cycle buffers cleared; the kernel and the
        dependency pattern are shared, so this is cheap enough for the cycle thread. The
        original must no longer be in use (the buffers are shared too)."""
        clone = copy.copy(self)
        clone.uid = uid
        clone.repaired = False
        for buffer in (clone.y, clone.r, clone.target, clone.poisoned, clone.raw, clone.bad_local):
            buffer.fill(0)
        return clone

    def output_ok(self, loop: int) -> bool:
        """The last raw output for global ``loop`` was finite and its states were healthy."""
        local = self.row[loop]
        return bool(np.isfinite(self.raw[local]) and not (self.repaired and self.poisoned[local]))

    def group_of(self, loop: int) -> list[int]:
        """Global loop indices of the group containing global loop ``loop``."""
        local = self.row[loop]
        for g in self.groups:
            if local in g:
                return [int(self.out_idx[i]) for i in g]
        return [loop]


def dependency(coeffs: CoefficientSet) -> np.ndarray:
    """Boolean m x p: output j depends on input i (through D or through the states).

    For ``lti``: input i drives the states it reaches in the graph with an edge t -> s wherever
    ``A[s, t] != 0``, starting from the states with ``B[s, i] != 0``; output j depends on it if
    ``D[j, i] != 0`` or ``C[j, s] != 0`` for one of those states. One breadth-first search per
    input, O(p n^2) for dense matrices (each state enters a frontier at most once per input)."""
    m, p = len(coeffs.outputs), len(coeffs.inputs)
    if coeffs.kind != "lti":
        return np.ones((m, p), dtype=bool)  # MPC: every output on every input
    c = coeffs.controller
    direct = _nonzero(c.D)
    if c.A.shape[0] == 0:
        return direct
    driven = _reached_states(_nonzero(c.A), _nonzero(c.B))  # n x p
    through = (_nonzero(c.C).astype(np.int32) @ driven.astype(np.int32)) > 0  # counts <= n: no overflow
    return direct | through


def _nonzero(a: np.ndarray) -> np.ndarray:
    return np.abs(a) > 0


def _reached_states(a: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """n x p: the states reachable from input i's ``sources[:, i]`` along ``a[s, t]`` (t -> s)."""
    successors = np.ascontiguousarray(a.T)  # row t: the states t feeds (rows gather faster than columns)
    reached = sources.copy()
    for i in range(reached.shape[1]):
        seen = reached[:, i]  # a view: marks land in ``reached``
        frontier = np.flatnonzero(seen)
        while frontier.size:
            new = np.any(successors[frontier], axis=0)
            new &= ~seen
            seen |= new
            frontier = np.flatnonzero(new)
    return reached


def groups(dep: np.ndarray, coeffs: CoefficientSet) -> list[list[int]]:
    """Connected components of outputs sharing an input (or, for LTI, a state), each sorted,
    in the order of their first output: a union-find over the non-zeros, linear in them."""
    m = dep.shape[0]
    parent = list(range(m))

    def root(j: int) -> int:
        while parent[j] != j:
            parent[j] = parent[parent[j]]
            j = parent[j]
        return j

    columns = [dep]
    c = coeffs.controller
    if coeffs.kind == "lti" and c.A.shape[0]:
        columns.append(np.abs(c.C) > 0)
    for pattern in columns:
        for col in pattern.T:  # the outputs sharing this input (or state) are one group
            rows = np.flatnonzero(col).tolist()
            for j in rows[1:]:
                a, b = root(rows[0]), root(j)
                if a != b:
                    parent[max(a, b)] = min(a, b)
    comps: dict[int, list[int]] = {}
    for j in range(m):
        comps.setdefault(root(j), []).append(j)
    return list(comps.values())


def _run(index: np.ndarray) -> slice | None:
    """``index`` as a slice if it is one ascending run (``a, a+1, ..., b-1``), else None."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return None

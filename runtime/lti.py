"""The discrete LTI controller kernel: one stacked matrix-vector product per independent block.

``[x(k+1)-; u_dev] = [[A, B], [C, D]] @ [x(k); e(k)]`` into preallocated buffers, then the
anti-windup correction ``x(k+1) = x(k+1)- + Kaw (u_applied - u_raw)`` once the runtime has
clamped the output. Nothing is allocated after construction. The per-cycle arithmetic
(:meth:`LtiKernel.step`, :meth:`LtiKernel.commit`) runs in C (``runtime/_lti_step.c``, bound
to this kernel's own numpy buffers); the rare paths (align, repair, reset) stay in numpy.

Structure: the C step is dense, so a 100-loop decentralized PI file stepped as one 200 x 200
product would spend 40,000 multiplications on 400 non-zeros. A larger controller is therefore
split into its independent blocks (connected components of the non-zero pattern of ``A``,
``B``, ``C``, ``D`` and ``Kaw`` over states, inputs and outputs), packed into chunks of at most
:data:`CHUNK_CELLS` matrix entries, one dense plan each: the work is linear in the loops of a
block-diagonal file, and a dense controller is one chunk, as before. Each chunk's terms are
those of the dense product in the same order, without its exact zeros, so the results are the
same.
"""

from __future__ import annotations

import math

import numpy as np

from protocol.coefficients import CoefficientSet
from runtime.kernel import ControllerKernel

try:
    from runtime._lti_step import StepPlan
except ImportError as exc:  # a source tree that pip has not built
    raise ImportError(
        "runtime._lti_step (the compiled LTI step) is not built: install fieldloop with "
        "`pip install -c constraints.txt -e .` (needs a C compiler and the Python headers)"
    ) from exc


SMALL = 24  # n + p + m at or below this: one plan, no block analysis (the boiler PI is 9)
CHUNK_CELLS = 256  # a chunk's stacked matrix stays at or below this many entries (or is one block)


class LtiKernel(ControllerKernel):
    """Runs one ``lti`` coefficient set's controller. Not thread-safe: one cycle manager owns it.

    Bumpless alignment: the state moves by ``pinv(C) (u_target - u_raw)``, the minimum-norm
    correction; outputs that no state reaches (a static gain, a row of ``C`` that is zero)
    keep their residual, which :meth:`align` returns.
    """

    def __init__(self, coeffs: CoefficientSet):
        c = coeffs.controller
        n, p, m = c.A.shape[0], c.B.shape[1], c.C.shape[0]
        self.n_states, self.n_inputs, self.n_outputs = n, p, m
        self._Kaw = np.ascontiguousarray(c.Kaw, dtype=float)
        self._u0 = np.array(coeffs.u0, dtype=float)
        self._u_raw = np.zeros(m)
        self._state_ok = np.zeros(n, dtype=bool)
        # Which outputs each state feeds (C column pattern), to isolate a numerical fault.
        self._state_feeds = np.abs(c.C.T) > 0  # n x m
        self._miss = np.zeros(m)
        self._dx = np.zeros(n)
        chunks = _chunks(c) if n + p + m > SMALL else None
        if chunks is None or len(chunks) == 1:
            self._chunked = False
            self._z = np.zeros(n + p)  # [x; e]
            self._w = np.zeros(n + m)  # [x_next_before_aw; u_dev]
            self._delta = np.zeros(m)
            self._state_pos = np.arange(n)
            # Holds views of the buffers above (not copies): numpy and C see the same state.
            self._plan = StepPlan(n, p, m, np.ascontiguousarray(np.block([[c.A, c.B], [c.C, c.D]]), dtype=float),
                                  self._Kaw, self._u0, self._z, self._w, self._u_raw, self._delta)
        else:
            self._chunked = True
            self._build_chunks(c, chunks)
        self._z_ok = np.zeros(len(self._z), dtype=bool)
        self._state_finite = False  # every state finite as the last commit left it (False: unknown)
        self._all_ok = b"\x01" * len(self._z)  # the bytes of an all-True _z_ok
        # Computed here, once: the switch-time alignment is then two small products.
        self._C_pinv = np.ascontiguousarray(np.linalg.pinv(c.C)) if n else np.zeros((0, m))

    def _build_chunks(self, c, chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
        """One plan per chunk, on views of flat buffers laid out chunk by chunk: ``z`` holds
        ``[x_c; e_c]`` of each chunk in turn, inputs and outputs are gathered into chunk order."""
        n, p, m = self.n_states, self.n_inputs, self.n_outputs
        self._in_perm = np.concatenate([ins for _, ins, _ in chunks]).astype(np.intp)
        self._out_perm = np.concatenate([outs for _, _, outs in chunks]).astype(np.intp)
        self._out_inv = np.argsort(self._out_perm)
        self._out_identity = bool(np.array_equal(self._out_perm, np.arange(m)))
        self._z, self._w, self._delta = np.zeros(n + p), np.zeros(n + m), np.zeros(m)
        self._yp, self._rp, self._uap = np.zeros(p), np.zeros(p), np.zeros(m)
        self._up = self._u_raw if self._out_identity else np.zeros(m)
        self._u0p = self._u0[self._out_perm].copy()
        self._state_pos = np.zeros(n, dtype=np.intp)
        self._plans, self._step_args, self._commit_args = [], [], []
        zi = pi = mi = 0
        for states, ins, outs in chunks:
            nc, pc, mc = len(states), len(ins), len(outs)
            M = np.ascontiguousarray(np.block([[c.A[np.ix_(states, states)], c.B[np.ix_(states, ins)]],
                                               [c.C[np.ix_(outs, states)], c.D[np.ix_(outs, ins)]]]), dtype=float)
            Kaw = np.ascontiguousarray(c.Kaw[np.ix_(states, outs)], dtype=float)
            wi = zi - pi + mi  # w holds [x_c; u_c] of each chunk in turn: n_c + m_c per chunk
            plan = StepPlan(nc, pc, mc, M, Kaw, self._u0p[mi:mi + mc], self._z[zi:zi + nc + pc],
                            self._w[wi:wi + nc + mc], self._up[mi:mi + mc], self._delta[mi:mi + mc])
            self._state_pos[states] = np.arange(zi, zi + nc)
            self._plans.append((plan, M, Kaw))  # the plan holds views: keep their owners alive
            self._step_args.append((plan, self._yp[pi:pi + pc], self._rp[pi:pi + pc]))
            self._commit_args.append((plan, self._uap[mi:mi + mc]))
            zi, pi, mi = zi + nc + pc, pi + pc, mi + mc

    @property
    def state(self) -> np.ndarray:
        """A read-only view of the controller state x(k)."""
        view = self._z[self._state_pos] if self._chunked else self._z[: self.n_states].view()
        view.setflags(write=False)
        return view

    def reset(self, x: np.ndarray | None = None) -> None:
        """Set the state (zero by default: u_raw = u0 at zero error)."""
        self._z[self._state_pos] = 0.0 if x is None else x
        self._state_finite = False

    def step(self, y: np.ndarray, r: np.ndarray) -> np.ndarray:
        """u_raw(k) = u0 + C x + D e with e = r - y; returns an internal buffer."""
        if not self._chunked:
            self._plan.step(y, r)
            return self._u_raw
        y.take(self._in_perm, out=self._yp)
        r.take(self._in_perm, out=self._rp)
        for plan, yc, rc in self._step_args:
            plan.step(yc, rc)
        if not self._out_identity:
            self._up.take(self._out_inv, out=self._u_raw)
        return self._u_raw

    def commit(self, u_applied: np.ndarray) -> None:
        """Advance the state with the output actually applied (anti-windup correction).

        A non-finite raw output contributes no correction: a NaN times a zero in ``Kaw``
        would otherwise poison every state through the matrix product.
        """
        if not self._chunked:
            self._state_finite = self._plan.commit(u_applied)
            return
        u_applied.take(self._out_perm, out=self._uap)
        finite = True
        for plan, uc in self._commit_args:
            finite = plan.commit(uc) and finite
        self._state_finite = finite

    def align(self, u_target: np.ndarray, y: np.ndarray, r: np.ndarray) -> float:
        """Minimum-norm state correction so that ``step(y, r)`` gives ``u_target``."""
        self.step(y, r)
        np.subtract(u_target, self._u_raw, out=self._miss)
        if self.n_states:
            np.dot(self._C_pinv, self._miss, out=self._dx)
            self._z[self._state_pos] += self._dx
            self._state_finite = False
            self.step(y, r)
            np.subtract(u_target, self._u_raw, out=self._miss)
        return float(np.max(np.abs(self._miss))) if self._miss.size else 0.0

    def repair(self, poisoned_outputs: np.ndarray) -> bool:
        """Zero every non-finite state; mark the outputs they feed in ``poisoned_outputs``
        (written only when it returns True).

        Returns True if anything was repaired. Called before :meth:`step`, so one loop's
        overflow never reaches the others through the stacked product.
        """
        n = self.n_states
        if self._state_finite or n == 0:  # the usual cycle: the C commit saw every state finite
            return False
        if n <= SMALL:
            if math.isfinite(sum(self._z[:n].tolist())):
                return False  # a finite sum means every state is finite (Python's never warns)
        else:
            np.isfinite(self._z, out=self._z_ok)  # numpy's sum could warn on inf - inf: no errstate here
            if self._z_ok.tobytes() == self._all_ok:
                return False
        states = self._z[self._state_pos]
        np.isfinite(states, out=self._state_ok)
        if self._state_ok.all():
            return False
        bad = ~self._state_ok
        self._z[self._state_pos[bad]] = 0.0
        np.any(self._state_feeds[bad], axis=0, out=poisoned_outputs)
        return True


def _chunks(c) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(states, inputs, outputs) of each chunk: the controller's independent blocks in the
    order of their first output, packed while a chunk's stacked matrix stays within
    :data:`CHUNK_CELLS` entries; indices ascending within a chunk (the dense product's order)."""
    # Only a controller too large for one plan gets here; scipy is loaded for it alone.
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n, p, m = c.A.shape[0], c.B.shape[1], c.C.shape[0]
    rows, cols = [], []
    # Nodes: states 0..n-1, inputs n..n+p-1, outputs n+p..n+p+m-1; an edge per non-zero.
    for matrix, r0, c0 in ((c.A, 0, 0), (c.B, 0, n), (c.C, n + p, 0), (c.D, n + p, n), (c.Kaw, 0, n + p)):
        r, k = np.nonzero(matrix)
        rows.append(r + r0)
        cols.append(k + c0)
    r, k = np.concatenate(rows), np.concatenate(cols)
    size = n + p + m
    _, labels = connected_components(coo_matrix((np.ones(len(r)), (r, k)), shape=(size, size)), directed=False)
    order = np.argsort(labels, kind="stable")
    bounds = np.flatnonzero(np.diff(labels[order])) + 1
    blocks = []
    for nodes in np.split(order, bounds):  # ascending within each block (a stable sort)
        states, ins, outs = nodes[nodes < n], nodes[(nodes >= n) & (nodes < n + p)] - n, nodes[nodes >= n + p] - n - p
        blocks.append((states, ins, outs, int(nodes[-1] if not len(outs) else outs[0] + n + p)))
    blocks.sort(key=lambda b: (b[3] < n + p, b[3]))  # blocks with outputs first, by their first output
    chunks: list[list] = []
    for states, ins, outs, _ in blocks:
        if chunks:
            cs, ci, co = chunks[-1]
            ns, ps, ms = len(cs) + len(states), len(ci) + len(ins), len(co) + len(outs)
            if (ns + ms) * (ns + ps) <= CHUNK_CELLS:
                chunks[-1] = [np.concatenate([cs, states]), np.concatenate([ci, ins]), np.concatenate([co, outs])]
                continue
        chunks.append([states, ins, outs])
    return [(np.sort(s_), np.sort(i_), np.sort(o_)) for s_, i_, o_ in chunks]

"""The loop's frequency response assembled from its blocks' linear models (`linearize`).

Every signal is taken as the continuous-time signal it is in the simulation (a discrete
block's output a staircase), and only its component at ω is kept (no aliases):

- a continuous block: Y = (C (jωI - A)⁻¹ B + D) U;
- a discrete block of period T reads its input at its ticks and holds its state, so its
  state is the staircase X = T ZOH_T(jω) z (zI - A)⁻¹ B U_d, z = e^{jωT},
  ZOH_T(jω) = (1 - e^{-jωT}) / (jωT), and Y = C X + D U. U_d is what it reads, over the
  beat of its rate with those upstream of it: U(jω)/T for an input that is no
  staircase; of a staircase of period T_s, the step read at tick k is d_k old, so
  U_d = mean_k e^{-jωd_k} U(jω) / (T ZOH_{T_s}(jω)) (exact: for T_s = T, or a whole
  multiple, it is e^{-jωδ} U / (T ZOH_T)). For a step at the reader's own tick, Drake's
  order decides: a source updated in the same phase (both discrete) is read as it was
  (a step late), an unrestricted update is handled first and read at once;
- a discrete block whose maps differ from tick to tick over its beat (a filter that
  acts only at the ticks with a new sample) is periodic: its state's component at ω is
  the mean over the beat of its periodic steady state, each tick's map with each tick's
  read (`_periodic_resolvent`);
- a feedthrough block: Y = D U.

The interconnection is solved as one complex linear system per ω, the chosen input
entries (the break) driven by the excitation instead of their source.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse

from hsvs_drake.studies.linearize import LeafModel, Port

_CHUNK = 256  # frequencies per batched solve
_SMALL_STATES = 40  # states up to which back substitution runs over all frequencies at once
_GRID_TOL = 1e-6  # relative tolerance of "the same period", "a whole multiple"


def zoh(s: np.ndarray, period: float) -> np.ndarray:
    """Zero-order hold (1 - e^{-sT})/(sT): a staircase of period T against its samples.

    Parameters
    ----------
    s : (K,) ndarray of complex
        Laplace variable jω, 1/s (nonzero).
    period : float
        T, s.

    Returns
    -------
    (K,) ndarray of complex
        ZOH_T(s), dimensionless.
    """
    return (1.0 - np.exp(-s * period)) / (s * period)


@dataclass
class _Block:
    model: LeafModel
    rows: np.ndarray  # global signal index of each output entry
    cols: np.ndarray  # global signal index feeding each input entry (-1: none)
    depends: np.ndarray  # (ny, nu) bool: output entry depends on input entry
    graph: scipy.sparse.csr_matrix  # (nx, nx): A's structure, x_i⁺ reads x_j


def _reachable(graph: scipy.sparse.csr_matrix, seeds: np.ndarray) -> np.ndarray:
    """(n, k) bool: the states each seed column reaches along `graph` (itself included).

    Breadth first, one sparse product per step: a delay line of a thousand steps (a
    0.2 s link at 1 kHz, 14 entries wide) is a thousand cheap steps, where the dense
    closure I + A + A² + … of its 14000 states would not fit in memory."""
    seen = seeds.copy()
    frontier = seeds
    while frontier.any():
        frontier = ((graph @ frontier.astype(np.float64)) > 0) & ~seen
        seen |= frontier
    return seen


def triangular_form(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, Z), A = Z T Zᴴ with T upper triangular: A itself when it is triangular already
    (a delay line's shift, in its order or reversed: exact, and no O(n³) Schur of its
    hundreds of states), else A's complex Schur form."""
    if not np.tril(A, -1).any():
        return A.astype(complex), np.eye(len(A))
    if not np.triu(A, 1).any():
        Z = np.eye(len(A))[::-1]  # reversed order: lower triangular becomes upper
        return (Z.T @ A @ Z).astype(complex), Z
    return scipy.linalg.schur(A.astype(complex), output="complex")


def _resolvent(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, w: np.ndarray, form: tuple | None = None
) -> np.ndarray:
    """(K, ny, nu) C (w_k I - A)⁻¹ B for every w_k, through A = Z T Zᴴ (T upper
    triangular, `triangular_form`, or `form` if given): (wI - T) Y = Zᴴ B."""
    T, Z = form if form is not None else triangular_form(A)
    R, CZ = Z.conj().T @ B, C @ Z
    return CZ @ _shifted_solve(T, w, np.broadcast_to(R, (len(w), *R.shape)))


def _shifted_solve(T: np.ndarray, w: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(K, n, m) Y with (w_k I - T) Y_k = R_k, T upper triangular: back substitution,
    row by row over all w at once for a small T, one LAPACK triangular solve per w for a
    large one (a delay line's hundreds of states)."""
    n = len(T)
    Y = np.zeros(R.shape, dtype=complex)
    if n > _SMALL_STATES:
        eye = np.eye(n)
        for k in range(len(w)):
            Y[k] = scipy.linalg.solve_triangular(w[k] * eye - T, R[k], check_finite=False)
        return Y
    for i in range(n - 1, -1, -1):
        rest = T[i, i + 1 :] @ Y[:, i + 1 :, :] if i + 1 < n else 0.0
        Y[:, i, :] = (R[:, i, :] + rest) / (w - T[i, i])[:, None]  # row i of (wI - T) Y = R
    return Y


def _periodic_resolvent(
    ticks: list[tuple[np.ndarray, np.ndarray]], C: np.ndarray, z: np.ndarray, read: np.ndarray
) -> np.ndarray:
    """(K, ny, nu) C mean_k ξ_k(z): the component at z of a periodic block's states.

    x_{k+1} = A_k x_k + B_k u_k over the N ticks of a period, the input entry m read at
    tick k as u_k = z^k read[k, m] u (its value's age at that tick, `LoopModel._reads`),
    has the steady state x_k = z^k ξ_k with ξ periodic: z ξ_{k+1} = A_k ξ_k + B_k W_k u,
    W_k = diag(read[:, k]). Its states' component at z (the rest goes to the harmonics
    z e^{2πin/N}, dropped as aliases are) is the mean of ξ_k over the period. With
    Φ_k = A_{k-1}⋯A_0 and Φ_{k,i} = A_{k-1}⋯A_i:
        ξ_0 = (z^N I - Φ_N)⁻¹ Σ_i z^i Φ_{N,i+1} B_i W_i      (periodicity ξ_N = ξ_0)
        ξ_k = z^{-k} Φ_k ξ_0 + Σ_{i<k} z^{-(k-i)} Φ_{k,i+1} B_i W_i
    For N = 1 and read = 1 it is C (zI - A)⁻¹ B (`_resolvent`).

    Parameters
    ----------
    ticks : list of (A_k, B_k)
        The maps at the N ticks, in order.
    C : (ny, n) ndarray
    z : (K,) ndarray of complex
        e^{jωT}.
    read : (K, N, nu) ndarray of complex
        Each input entry's read at each tick, relative to z^k u.
    """
    N, n = len(ticks), len(ticks[0][0])
    Phi = [np.eye(n)]  # Φ_k
    for A, _ in ticks:
        Phi.append(A @ Phi[-1])
    # Φ_{N,i+1} B_i, and C Φ_{i+d,i+1} B_i for each i and lag d >= 1.
    tail = []
    lag = np.zeros((N, N, C.shape[0], ticks[0][1].shape[1]))
    for i in range(N):
        v = ticks[i][1]
        for k in range(i + 1, N):
            lag[i, k - i] = C @ v
            v = ticks[k][0] @ v
        tail.append(v)
    T, Z = scipy.linalg.schur(Phi[N].astype(complex), output="complex")
    K, ny, nu = len(z), C.shape[0], read.shape[2]
    zi = z[:, None] ** np.arange(N)[None, :]  # (K, N) z^i
    # Sums over ticks as matrix products (BLAS), not multi-operand einsum loops.
    ZT = (Z.conj().T @ np.array(tail, dtype=complex)).transpose(2, 0, 1)  # (nu, N, n)
    r = np.matmul((zi[:, :, None] * read).transpose(2, 0, 1), ZT).transpose(1, 2, 0)  # Σ_i z^i Zᴴ Φ B_i W_i
    Y = _shifted_solve(T, z**N, r)  # (z^N I - T) Y = r
    CPZ = np.array([C @ P for P in Phi[:N]]) @ Z  # (N, ny, n) C Φ_k Z
    left = ((1.0 / zi) @ CPZ.reshape(N, -1)).reshape(K, ny, n)  # Σ_k z^-k C Φ_k Z
    by_lag = ((1.0 / zi) @ lag.transpose(1, 0, 2, 3).reshape(N, -1)).reshape(K, N, ny, nu)
    direct = np.einsum("kim,kiym->kym", read, by_lag)  # Σ_i W_i Σ_d z^-d C Φ_{i+d,i+1} B_i
    return (left @ Y + direct) / N


def _depends(m: LeafModel, graph: scipy.sparse.csr_matrix) -> np.ndarray:
    """(ny, nu) bool: which output entries the input entries reach."""
    d = m.D != 0
    if m.A.size:
        d = d | (((m.C != 0).astype(np.float64) @ _reachable(graph, m.B != 0)) > 0)
    return d


class LoopModel:
    """The blocks' linear models joined as the diagram joins them.

    Parameters
    ----------
    models : list of LeafModel
        The blocks (`linearize.linearize_loop`).
    sources : dict
        For each leaf input port, the leaf output port feeding it (`FlatDiagram.sources`).
    """

    def __init__(self, models: list[LeafModel], sources: dict[Port, Port]):
        self.index: dict[Port, int] = {}  # output port -> first global signal index
        n = 0
        for m in models:
            for port, size in m.outputs:
                self.index[port] = n
                n += size
        self.size = n
        self.blocks = []
        for m in models:
            rows = np.concatenate([np.arange(self.index[p], self.index[p] + k) for p, k in m.outputs] or [[]])
            cols = []
            for port, size in m.inputs:
                src = sources.get(port)
                start = self.index.get(src, -1) if src is not None else -1
                cols.extend(range(start, start + size) if start >= 0 else [-1] * size)
            graph = scipy.sparse.csr_matrix(m.A != 0, dtype=np.float64)
            self.blocks.append(
                _Block(m, rows.astype(int), np.array(cols, dtype=int), _depends(m, graph), graph)
            )
        self.grid = self._grids()
        self._forms: dict[tuple, tuple] = {}

    def entry(self, port: Port, k: int) -> int:
        """Global signal index of entry `k` of output `port`."""
        return self.index[port] + k

    def _grids(self) -> list:
        """Each signal's staircase grid (period, offset), or None (continuous or mixed)."""
        grid: list = [None] * self.size
        for _ in range(len(self.blocks) + 1):
            changed = False
            for b in self.blocks:
                m = b.model
                for r, row in enumerate(b.rows):
                    feeds = {grid[c] if c >= 0 else None for c in b.cols[m.D[r] != 0]}
                    own = (m.period, m.offset, m.order) if m.kind == "discrete" else None
                    g = (
                        (own if feeds <= {own} else None)
                        if own
                        else (feeds.pop() if len(feeds) == 1 else None)
                    )
                    if grid[row] != g:
                        grid[row], changed = g, True
            if not changed:
                return grid
        return grid

    def _reads(self, b: _Block, s: np.ndarray) -> np.ndarray:
        """(K, N, nu) U_d / U of each input entry of discrete block `b` at each tick of
        its beat (module docstring): 1/T for an input that is no staircase; for a
        staircase of period T_s, e^{-jω d_k} / (T ZOH_{T_s}(jω)), d_k the age at tick k
        of the step it reads (a step at the tick itself is read at once if Drake handles
        the source's update first, unrestricted before discrete, else a step late)."""
        m = b.model
        T, N = m.period, max(m.beat, 1)
        t = m.start + T * np.arange(N)  # the ticks of its beat
        out = np.full((len(s), N, len(b.cols)), 1.0 / T, dtype=complex)
        for j, c in enumerate(b.cols):
            g = self.grid[c] if c >= 0 else None
            if g is None:
                continue
            Ts, offset, order = g
            steps = np.floor((t - offset) / Ts + _GRID_TOL)  # the last step at or before t
            on_tick = np.abs(t - offset - steps * Ts) < _GRID_TOL * min(T, Ts)
            steps = steps - (on_tick & (order >= m.order))  # read as it was
            age = t - offset - steps * Ts
            out[:, :, j] = np.exp(-s[:, None] * age[None, :]) / (T * zoh(s, Ts))[:, None]
        return out

    def _form(self, b: _Block, states: np.ndarray, A: np.ndarray) -> tuple:
        """`triangular_form` of block `b`'s A on `states`, computed once per LoopModel
        (every chunk of frequencies and every axis asks for the same)."""
        key = (id(b), states.tobytes())
        if key not in self._forms:
            self._forms[key] = triangular_form(A)
        return self._forms[key]

    def _transfer(self, b: _Block, rows: np.ndarray, cols: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(K, len(rows), len(cols)) of block `b`'s output entries `rows` per input `cols`."""
        m = b.model
        D = m.D[np.ix_(rows, cols)].astype(complex)
        if m.kind == "feedthrough" or not m.A.size:
            return np.broadcast_to(D, (len(s), *D.shape))
        # The states the inputs reach and the outputs read, only.
        states = (
            _reachable(b.graph, (m.B[:, cols] != 0).any(axis=1)[:, None])[:, 0]
            & (_reachable(b.graph.T.tocsr(), (m.C[rows] != 0).any(axis=0)[:, None])[:, 0])
        )
        A, B, C = m.A[np.ix_(states, states)], m.B[np.ix_(states, cols)], m.C[np.ix_(rows, states)]
        if m.kind == "continuous":
            return _resolvent(A, B, C, s, self._form(b, states, A)) + D
        T = m.period
        w = np.exp(s * T)  # z
        scale = T * zoh(s, T) * w  # T ZOH_T z
        reads = self._reads(b, s)[:, :, cols]
        if m.ticks:  # periodic: each tick's map with each tick's reads
            ticks = [(Ak[np.ix_(states, states)], Bk[np.ix_(states, cols)]) for Ak, Bk in m.ticks]
            G = _periodic_resolvent(ticks, C, w, reads)
        else:  # time-invariant: what it reads over the beat, its component at ω
            G = _resolvent(A, B, C, w, self._form(b, states, A)) * reads.mean(axis=1)[:, None, :]
        return scale[:, None, None] * G + D

    def response(self, omega: np.ndarray, inject: list[tuple[Port, int]], measure: int) -> np.ndarray:
        """Y_measure / excitation at each ω, the input entries `inject` driven by the
        excitation instead of their sources.

        Parameters
        ----------
        omega : (K,) ndarray
            Frequencies, rad/s (positive).
        inject : list of ((str, int), int)
            (leaf input port, entry) of every input entry the excitation drives.
        measure : int
            Global index of the measured signal (`entry`).

        Returns
        -------
        (K,) ndarray of complex
            The response at `omega`.
        """
        injected = self._injected(inject)
        keep = self._relevant(injected, measure)
        pos = {g: i for i, g in enumerate(keep)}
        out = np.zeros(len(omega), dtype=complex)
        for start in range(0, len(omega), _CHUNK):
            s = 1j * np.asarray(omega[start : start + _CHUNK], dtype=float)
            M = np.broadcast_to(np.eye(len(keep), dtype=complex), (len(s), len(keep), len(keep))).copy()
            rhs = np.zeros((len(s), len(keep)), dtype=complex)
            for bi, b in enumerate(self.blocks):
                rows = np.array([r for r, g in enumerate(b.rows) if g in pos], dtype=int)
                fed = [(j, c) for j, c in enumerate(b.cols) if (bi, j) in injected or c in pos]
                if not len(rows) or not fed:
                    continue
                cols = np.array([j for j, _ in fed], dtype=int)
                G = self._transfer(b, rows, cols, s)
                ri = np.array([pos[b.rows[r]] for r in rows])
                for k, (j, c) in enumerate(fed):
                    if (bi, j) in injected:
                        rhs[:, ri] += G[:, :, k]
                    else:
                        M[:, ri, pos[c]] -= G[:, :, k]
            out[start : start + len(s)] = np.linalg.solve(M, rhs[..., None])[:, pos[measure], 0]
        return out

    def _injected(self, inject: list[tuple[Port, int]]) -> set[tuple[int, int]]:
        """(block number, input entry) of each injected entry."""
        out = set()
        for bi, b in enumerate(self.blocks):
            k = 0
            for port, size in b.model.inputs:
                out |= {(bi, k + e) for p, e in inject if p == port}
                k += size
        return out

    def _relevant(self, injected: set[tuple[int, int]], measure: int) -> list[int]:
        """The signals the excitation reaches and the measured signal depends on."""
        succ: dict[int, set[int]] = {}
        start: set[int] = set()
        for bi, b in enumerate(self.blocks):
            for j, c in enumerate(b.cols):
                targets = {int(b.rows[r]) for r in np.flatnonzero(b.depends[:, j])}
                if (bi, j) in injected:
                    start |= targets
                elif c >= 0:
                    succ.setdefault(int(c), set()).update(targets)
        pred: dict[int, set[int]] = {}
        for a, targets in succ.items():
            for t in targets:
                pred.setdefault(t, set()).add(a)
        forward = _walk(start, succ)
        backward = _walk({measure}, pred)
        keep = sorted(forward & backward)
        if measure not in keep:
            raise ValueError("the excitation does not reach the measured signal: the loop is open")
        return keep


def _walk(start: set[int], edges: dict[int, set[int]]) -> set[int]:
    seen, todo = set(start), list(start)
    while todo:
        for t in edges.get(todo.pop(), ()):
            if t not in seen:
                seen.add(t)
                todo.append(t)
    return seen

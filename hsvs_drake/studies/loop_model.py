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
  read (`_periodic_parts`);
- a feedthrough block: Y = D U.

The interconnection is solved as one complex linear system per ω, the chosen input
entries (the break) driven by the excitation instead of their source; a block's A by its
Markov parameters if nilpotent (a delay line: exact), else by its strong components.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
from scipy.sparse.csgraph import connected_components

from hsvs_drake.studies.linearize import LeafModel, Port

_CHUNK = 256  # frequencies per batched solve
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
    Breadth first, one sparse product per step: the dense closure I + A + A² + … of a
    long delay line's thousands of states would not fit in memory."""
    seen = seeds.copy()
    frontier = seeds
    while frontier.any():
        frontier = ((graph @ frontier.astype(np.float64)) > 0) & ~seen
        seen |= frontier
    return seen


class ShiftedSolver:
    """Y with (w_k I - M) Y_k = R_k for many w_k, M taken by its strong components:
    block triangular in their order, solved level by level (a level reads only lower
    ones: one sparse product), a one-state component by a division, a larger one by its
    own Schur form. An EKF's hyperperiod map (367 states: one 16-state component and its
    IMU buffer's shift register, 6000 nonzeros) is a few sparse products per frequency,
    where the Schur form of the whole was a dense 367² triangular solve per frequency."""

    def __init__(self, M: np.ndarray):
        self.n = n = len(M)
        self.steps = []  # per level: (states, their reads of lower levels, one-state, larger)
        if not n:
            return
        count, label = connected_components(scipy.sparse.csr_matrix(M != 0), connection="strong")
        i, j = np.nonzero(M)
        out = label[i] != label[j]  # entries between components
        reads = scipy.sparse.csr_matrix((np.ones(out.sum()), (label[i[out]], label[j[out]])), (count, count))
        reads.data[:] = 1.0  # repeated entries were summed
        level = np.zeros(count)
        for _ in range(count):  # one level above the highest it reads (the components: a DAG)
            higher = reads.multiply(level[None, :] + 1.0).max(axis=1).toarray().ravel()
            if np.array_equal(higher, level):
                break
            level = higher
        between = scipy.sparse.csr_matrix((M[i[out], j[out]].astype(complex), (i[out], j[out])), (n, n))
        sizes = np.bincount(label, minlength=count)
        for lv in np.unique(level):
            comps = np.flatnonzero(level == lv)
            states = np.flatnonzero(np.isin(label, comps))
            one = np.flatnonzero(sizes[label[states]] == 1)
            blocks = []
            for c in comps[sizes[comps] > 1]:
                pos = np.flatnonzero(label[states] == c)
                T, Z = scipy.linalg.schur(
                    M[np.ix_(states[pos], states[pos])].astype(complex), output="complex"
                )
                blocks.append((pos, T, Z))
            lower = between[states]
            if lower.nnz > 0.1 * len(states) * n:  # dense rows: BLAS, not CSR
                lower = lower.toarray()
            self.steps.append((states, lower, one, M[states[one], states[one]], blocks))

    def solve(self, w: np.ndarray, R: np.ndarray) -> np.ndarray:
        """(K, n, m) Y for (K,) w and (K, n, m) R."""
        K, m = len(w), R.shape[2]
        Y = np.zeros((self.n, K * m), dtype=complex)  # state-major: sparse products on the left
        for states, lower, one, d, blocks in self.steps:
            rhs = R[:, states, :].transpose(1, 0, 2).reshape(len(states), -1) + lower @ Y
            Y[states[one]] = rhs[one] / np.repeat(w[None, :] - d[:, None], m, axis=1)
            for pos, T, Z in blocks:  # (wI - Z T Zᴴ) y = b: (wI - T) Zᴴ y = Zᴴ b
                zb = (Z.conj().T @ rhs[pos]).reshape(-1, K, m).transpose(1, 0, 2)
                Y[states[pos]] = Z @ _shifted_solve(T, w, zb).transpose(1, 0, 2).reshape(len(pos), K * m)
        return Y.reshape(self.n, K, m).transpose(1, 0, 2)


def _resolvent(A: np.ndarray, B: np.ndarray, C: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(K, ny, nu) C (w_k I - A)⁻¹ B for every w_k (`ShiftedSolver`)."""
    return C @ ShiftedSolver(A).solve(w, np.broadcast_to(B, (len(w), *B.shape)))


def _shifted_solve(T: np.ndarray, w: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(K, n, m) Y with (w_k I - T) Y_k = R_k, T upper triangular: back substitution,
    row by row over all w at once (T is one strong component of a `ShiftedSolver`)."""
    n = len(T)
    Y = np.zeros(R.shape, dtype=complex)
    for i in range(n - 1, -1, -1):
        rest = T[i, i + 1 :] @ Y[:, i + 1 :, :] if i + 1 < n else 0.0
        Y[:, i, :] = (R[:, i, :] + rest) / (w - T[i, i])[:, None]  # row i of (wI - T) Y = R
    return Y


def _periodic_parts(ticks: list[tuple[np.ndarray, np.ndarray]], C: np.ndarray) -> tuple:
    """What no frequency changes of C mean_k ξ_k(z), the component at z of a periodic
    block's states (`_periodic_at`; once per model, not per chunk and axis).

    x_{k+1} = A_k x_k + B_k u_k over the N ticks of a period, the input entry m read at
    tick k as u_k = z^k read[k, m] u (its value's age at that tick, `LoopModel._reads`),
    has the steady state x_k = z^k ξ_k with ξ periodic: z ξ_{k+1} = A_k ξ_k + B_k W_k u,
    W_k = diag(read[:, k]). Its states' component at z (the rest goes to the harmonics
    z e^{2πin/N}, dropped as aliases are) is the mean of ξ_k over the period. With
    Φ_k = A_{k-1}⋯A_0 and Φ_{k,i} = A_{k-1}⋯A_i:
        ξ_0 = (z^N I - Φ_N)⁻¹ Σ_i z^i Φ_{N,i+1} B_i W_i      (periodicity ξ_N = ξ_0)
        ξ_k = z^{-k} Φ_k ξ_0 + Σ_{i<k} z^{-(k-i)} Φ_{k,i+1} B_i W_i
    For N = 1 and read = 1 it is C (zI - A)⁻¹ B (`_resolvent`). `ticks`: the N ticks'
    (A_k, B_k) in order; C (ny, n). Returns a `ShiftedSolver` of Φ_N, Φ_{N,i+1} B_i,
    C Φ_k and the lags C Φ_{i+d,i+1} B_i."""
    N, n = len(ticks), len(ticks[0][0])
    maps = [scipy.sparse.csr_matrix(A) for A, _ in ticks]  # an EKF's: mostly its buffer's shift
    Phi = [scipy.sparse.identity(n, format="csr")]  # Φ_k
    for A in maps:
        Phi.append(A @ Phi[-1])
    # Φ_{N,i+1} B_i, and C Φ_{i+d,i+1} B_i for each i and lag d >= 1.
    tail = []
    lag = np.zeros((N, N, C.shape[0], ticks[0][1].shape[1]))
    for i in range(N):
        v = ticks[i][1]
        for k in range(i + 1, N):
            lag[i, k - i] = C @ v
            v = maps[k] @ v
        tail.append(v)
    tails = np.array(tail, dtype=complex).transpose(2, 0, 1)  # (nu, N, n)
    CP = np.array([(P.T @ C.T).T for P in Phi[:N]]).reshape(N, -1)  # (N, ny n) C Φ_k
    return ShiftedSolver(Phi[N].toarray()), tails, CP, lag.transpose(1, 0, 2, 3).reshape(N, -1), C.shape[0]


def _periodic_at(parts: tuple, z: np.ndarray, read: np.ndarray) -> np.ndarray:
    """(K, ny, nu) C mean_k ξ_k(z) at z (K,) = e^{jωT} from `_periodic_parts`, read (K, N, nu)
    each input entry's read at each tick relative to z^k u."""
    solver, tails, CP, lags, ny = parts
    K, N, nu = read.shape
    n = solver.n
    zi = z[:, None] ** np.arange(N)[None, :]  # (K, N) z^i
    # Sums over ticks as matrix products (BLAS), not multi-operand einsum loops.
    r = np.matmul((zi[:, :, None] * read).transpose(2, 0, 1), tails).transpose(1, 2, 0)  # Σ_i z^i Φ B_i W_i
    Y = solver.solve(z**N, r)  # (z^N I - Φ_N) Y = r
    left = ((1.0 / zi) @ CP).reshape(K, ny, n)  # Σ_k z^-k C Φ_k
    by_lag = ((1.0 / zi) @ lags).reshape(K, N, ny, nu)
    direct = np.einsum("kim,kiym->kym", read, by_lag)  # Σ_i W_i Σ_d z^-d C Φ_{i+d,i+1} B_i
    return (left @ Y + direct) / N


def _markov(A: scipy.sparse.csr_matrix, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lags (L,), H (L, ny, nu)): the nonzero Markov parameters H_i = C A^{lags_i} B of a
    nilpotent A (an acyclic graph, `_acyclic`: a delay line's shift register, any FIR),
    C (wI - A)⁻¹ B = Σ_k C A^k B w^{-(k+1)} exactly, the sum ending where A^k B is 0 (at
    the longest path). One sparse product per step: a 0.2 s delay line's 2800 states are
    200 steps of 14 columns, where its dense solve was 2800² per frequency."""
    lags, H, v = [], [], np.asarray(B, dtype=float)
    for k in range(len(B) + 1):
        if not v.any():  # past the longest path
            break
        if (h := C @ v).any():
            lags.append(k)
            H.append(h)
        v = A @ v
    return np.array(lags, dtype=int), np.array(H).reshape(len(H), C.shape[0], B.shape[1])


def _acyclic(graph: scipy.sparse.csr_matrix) -> bool:
    """Whether a state graph has no cycle (no self-loop, each strong component one
    state): its A is nilpotent, whatever its values."""
    strong = connected_components(graph, connection="strong")[0]
    return strong == graph.shape[0] and not graph.diagonal().any()


def _time_invariant(part: tuple, w: np.ndarray) -> np.ndarray:
    """(K, ny, nu) C (w_k I - A)⁻¹ B from `LoopModel._prepared`'s "fir" or "solve" part."""
    if part[0] == "fir":  # Σ_i H_i w^{-(lags_i + 1)}
        _, lags, H = part
        flat = H.reshape(len(H), H.shape[1] * H.shape[2])  # H may be (0, ny, nu): no lags
        return (w[:, None] ** -(lags[None, :] + 1.0) @ flat).reshape(len(w), *H.shape[1:])
    _, solver, B, C = part
    return C @ solver.solve(w, np.broadcast_to(B, (len(w), *B.shape)))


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
        self._parts: dict[tuple, tuple] = {}  # `_prepared`, per block, rows and columns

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

    def _prepared(self, b: _Block, rows: np.ndarray, cols: np.ndarray) -> tuple:
        """(D, part): what block `b`'s transfer from inputs `cols` to outputs `rows` needs
        that no frequency changes, once per LoopModel (every chunk and axis asks for it).
        On the states the inputs reach and the outputs read: ("periodic", `_periodic_parts`),
        ("fir", `_markov`) for a nilpotent A (a delay line), else ("solve", `ShiftedSolver`, B, C)."""
        key = (id(b), rows.tobytes(), cols.tobytes())
        if key in self._parts:
            return self._parts[key]
        m = b.model
        states = np.flatnonzero(
            _reachable(b.graph, (m.B[:, cols] != 0).any(axis=1)[:, None])[:, 0]
            & (_reachable(b.graph.T.tocsr(), (m.C[rows] != 0).any(axis=0)[:, None])[:, 0])
        )
        B, C = m.B[np.ix_(states, cols)], m.C[np.ix_(rows, states)]
        if m.kind == "discrete" and m.ticks:
            ticks = [(Ak[np.ix_(states, states)], Bk[np.ix_(states, cols)]) for Ak, Bk in m.ticks]
            part = ("periodic", _periodic_parts(ticks, C))
        elif _acyclic(b.graph[states][:, states]):
            part = ("fir", *_markov(scipy.sparse.csr_matrix(m.A)[states][:, states], B, C))
        else:
            part = ("solve", ShiftedSolver(m.A[np.ix_(states, states)]), B, C)
        self._parts[key] = (m.D[np.ix_(rows, cols)].astype(complex), part)
        return self._parts[key]

    def _transfer(self, b: _Block, rows: np.ndarray, cols: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(K, len(rows), len(cols)) of block `b`'s output entries `rows` per input `cols`."""
        m = b.model
        if m.kind == "feedthrough" or not m.A.size:
            D = m.D[np.ix_(rows, cols)].astype(complex)
            return np.broadcast_to(D, (len(s), *D.shape))
        D, part = self._prepared(b, rows, cols)
        if m.kind == "continuous":
            return _time_invariant(part, s) + D
        T = m.period
        w = np.exp(s * T)  # z
        scale = T * zoh(s, T) * w  # T ZOH_T z
        reads = self._reads(b, s)[:, :, cols]
        if part[0] == "periodic":  # each tick's map with each tick's reads
            G = _periodic_at(part[1], w, reads)
        else:  # time-invariant: what it reads over the beat, its component at ω
            G = _time_invariant(part, w) * reads.mean(axis=1)[:, None, :]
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

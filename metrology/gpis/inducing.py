"""A GP whose cost grows with the explored surface, not with the contacts: the projected process.

The exact posterior (`ExactGP`) costs O(N²) a query and an update and N² of memory. The squared
exponential kernel at a 10 mm length scale is far smoother than the contacts are dense (about one
a square millimetre on OBJ.6), so the posterior is a function of far fewer degrees of freedom than
N. The projected process (deterministic training conditional, Seeger et al. 2003; Quiñonero-
Candela & Rasmussen 2005) keeps M inducing points Z and replaces k(x, x') between data by its
Nyström projection Q = k(x, Z) K_ZZ⁻¹ k(Z, x'):

    μ(x)  = m + k(x, Z) Σ⁻¹ K_ZX (y - m) / σ²,        Σ = K_ZZ + K_ZX K_XZ / σ²
    σ²(x) = k(x, x) - Q(x, x) + k(x, Z) Σ⁻¹ k(Z, x)

Held in the stable form Σ = L_Z B L_Zᵀ, B = I + A Aᵀ, A = L_Z⁻¹ K_ZX / σ (L_Z the Cholesky factor
of K_ZZ + jitter): B ≥ I, so it factorises however close the inducing points lie. Both factors are
`LowerTriangular`s (the lower triangle in panels of rows: half a square's memory, grown without
moving anything). A query solves L_Z and L_B (O(M²)). An update borders L_Z and L_B with the new
inducing points' rows and adds the new points' A Aᵀ to B by rotating L_B (O(M² m); B itself is
never held); neither reads the N points, except that new inducing points need their kernel against
the data within the kernel's reach (O(M N) kernel values, the one cost that still sees N).

The inducing points are a Poisson-disc subsample of the data: a point becomes one when it lies
farther than `spacing_mm` from every inducing point before it, in the order the data came, so Z
covers wherever data are and grows with the explored surface, and a model rebuilt from a
checkpoint's training set has the same Z. At a quarter of the length scale the surface lies within
a micrometre or two of the exact GP's and the variance within a few per cent near the data
(tests/test_inducing.py; BENCHMARKS.md "Scale").
"""

from __future__ import annotations

import math

import numpy as np
import torch

from metrology.gpis.gp import (
    DTYPE,
    FUSED_QUERY_MAX,
    GPError,
    TrainingSet,
    in_chunks,
    prior_answer,
)
from metrology.gpis.kernels import Kernel

JITTER = (
    1e-8  # added to K_ZZ's diagonal, times the kernel's variance: below the noise a GP resolves
)
DATA_CHUNK_ELEMENTS = 4_000_000  # M x chunk of data points per kernel block (32 MB of float64)
# ... where new inducing points sum over the data: 2 MB blocks stay in cache between the kernel's
# passes and the product (1.6 times faster than 32 MB ones at the end of OBJ.6)
GROWTH_CHUNK_ELEMENTS = 250_000
PANEL_ROWS = 512  # a LowerTriangular's rows per panel (a multiple of UPDATE_BLOCK)
QUERY_CHUNK_ELEMENTS = 2_000_000
UPDATE_RANK_MAX = 256  # up to this many new points update L_B in place (O(M² m)); more refactorise
UPDATE_BLOCK = 64  # the columns of L_B a step of the rank-m update rotates at once


class LowerTriangular:
    """A lower-triangular m x m matrix held as panels of PANEL_ROWS rows, panel k (rows kP … kP + P)
    with only the columns up to its last row, (k + 1)P: half the square's memory, and it grows by
    filling the last panel's rows or adding a panel, nothing moved. (A square grown in place moved
    every row; one reallocated held the old and the new a while, and kept a tenth of room spare:
    2.4 times the triangle's memory in all, 0.9 GB of the large dome's 1.7 GB.)

    A panel is two tensors: its rows left of its diagonal block (P x kP) and the diagonal block
    (P x P), each contiguous — a triangular solve with a block sliced out of a wider panel made
    torch copy it first, which made a planner query at M = 1,813 2.5 times dearer — and the
    diagonal block is the identity's past row m, so the last panel's solves go through the
    whole block (the unused rows padded with zeros) without slicing it either.

    The products a factor takes part in (solves with it and its transpose, products from the left,
    its rank-k update) go a panel at a time; entries above the diagonal stay zero."""

    def __init__(self, device: torch.device, rows: int = PANEL_ROWS):
        if rows % UPDATE_BLOCK:
            raise ValueError(f"panel rows ({rows}) must be a multiple of {UPDATE_BLOCK}")
        self.device, self.rows = device, rows
        self.offs: list[torch.Tensor] = []  # panel k's rows left of its diagonal block (P, kP)
        self.diags: list[torch.Tensor] = []  # panel k's diagonal block (P, P)
        self.m = 0

    def blocks(self):
        """(r0, r1, the panel's rows r0:r1 left of the diagonal block (r1 - r0, r0), its diagonal
        block (P, P): the identity's past row r1) for every panel in use."""
        for k, (off, diag) in enumerate(zip(self.offs, self.diags, strict=True)):
            r0 = k * self.rows
            r1 = min(r0 + self.rows, self.m)
            if r1 > r0:
                yield r0, r1, off[: r1 - r0], diag

    def grow(self, m: int) -> None:
        """Size m >= the present one; the new rows the identity's until written."""
        while len(self.diags) * self.rows < m:
            k = len(self.diags)
            self.offs.append(
                torch.zeros((self.rows, k * self.rows), dtype=DTYPE, device=self.device)
            )
            self.diags.append(torch.eye(self.rows, dtype=DTYPE, device=self.device))
        self.m = m

    def _write(self, a: int, b: int, c0: int, values: torch.Tensor) -> None:
        """Rows a … b (within one panel), columns c0 … c0 + w, from values (b - a, w)."""
        k = a // self.rows
        r0, c1 = k * self.rows, c0 + values.shape[1]
        if c0 < r0:
            self.offs[k][a - r0 : b - r0, c0 : min(c1, r0)] = values[:, : min(c1, r0) - c0]
        if c1 > r0:
            lo = max(c0, r0)
            self.diags[k][a - r0 : b - r0, lo - r0 : c1 - r0] = values[:, lo - c0 :]

    def _panels_of(self, r0: int, k: int):
        """(a, b) for each panel's share of rows r0 … r0 + k."""
        for p in range(r0 // self.rows, len(self.diags)):
            a, b = max(r0, p * self.rows), min((p + 1) * self.rows, r0 + k)
            if a >= b:
                break
            yield a, b

    def set_rows(self, r0: int, values: torch.Tensor) -> None:
        """Rows r0 … r0 + k from values (k, r0 + k), lower triangular in its last k columns."""
        for a, b in self._panels_of(r0, len(values)):
            self._write(a, b, 0, values[a - r0 : b - r0, :b])

    def border(self, left: torch.Tensor, corner: torch.Tensor) -> None:
        """Add k rows [left corner]: left (k, m) the new rows' columns below the present ones,
        corner (k, k) lower triangular (written where they go, not joined first)."""
        r0, k = self.m, len(corner)
        self.grow(r0 + k)
        for a, b in self._panels_of(r0, k):
            if r0:
                self._write(a, b, 0, left[a - r0 : b - r0])
            self._write(a, b, r0, corner[a - r0 : b - r0, : b - r0])

    def gram(self) -> torch.Tensor:
        """The square L Lᵀ (m, m), block by block from the panels (no dense L beside it): for
        refactorising, where B is the one square held."""
        out = torch.empty((self.m, self.m), dtype=DTYPE, device=self.device)
        parts = list(self.blocks())
        for i, (a0, a1, Oi, Di) in enumerate(parts):
            for b0, b1, Oj, Dj in parts[: i + 1]:
                kj = b1 - b0
                Lij = Oi[:, b0:b1] if b0 < a0 else Di[: a1 - a0, :kj]  # L_i's columns b0:b1
                block = Lij @ Dj[:kj, :kj].T  # L_j's columns stop at b1
                if b0:
                    block.addmm_(Oi[:, :b0], Oj.T)
                out[a0:a1, b0:b1] = block
                if b0 != a0:
                    out[b0:b1, a0:a1] = block.T
        return out

    def identity(self, m: int) -> None:
        """The m x m identity."""
        self.offs, self.diags, self.m = [], [], 0
        self.grow(m)

    def dense(self) -> torch.Tensor:
        """The square (m, m): for tests and refactorisation."""
        out = torch.zeros((self.m, self.m), dtype=DTYPE, device=self.device)
        for r0, r1, off, diag in self.blocks():
            out[r0:r1, :r0] = off
            out[r0:r1, r0:r1] = diag[: r1 - r0, : r1 - r0]
        return out

    def assign(self, L: torch.Tensor) -> None:
        """Hold the square L (m, m), lower triangular (zero above the diagonal)."""
        self.offs, self.diags, self.m = [], [], 0
        self.grow(len(L))
        self.set_rows(0, L)

    def _diagonal_solve(self, diag: torch.Tensor, x: torch.Tensor, transposed: bool):
        """diag⁻¹ x (or diag⁻ᵀ x) for the first len(x) rows: a last panel's rows padded with
        zeros to the whole block, whose unused rows are the identity's."""
        k = len(x)
        if k < self.rows:
            x = torch.cat([x, x.new_zeros((self.rows - k, x.shape[1]))])
        A = diag.T if transposed else diag
        return torch.linalg.solve_triangular(A, x, upper=transposed)[:k]

    def solve(self, b: torch.Tensor) -> torch.Tensor:
        """L⁻¹ b for b (m, q): forward, a panel at a time."""
        x = b.clone()
        for r0, r1, off, diag in self.blocks():
            if r0:
                x[r0:r1] -= off @ x[:r0]
            x[r0:r1] = self._diagonal_solve(diag, x[r0:r1], transposed=False)
        return x

    def solve_t(self, b: torch.Tensor) -> torch.Tensor:
        """L⁻ᵀ b for b (m, q): backward, a panel at a time (the panel's product as rows, which MKL
        does ten times faster than a transposed panel into a few columns on this AMD VM)."""
        x = b.clone()
        for r0, r1, off, diag in reversed(list(self.blocks())):
            x[r0:r1] = self._diagonal_solve(diag, x[r0:r1], transposed=True)
            if r0:
                x[:r0] -= (x[r0:r1].T @ off).T
        return x

    def left(self, X: torch.Tensor) -> torch.Tensor:
        """X L for X (q, m)."""
        out = torch.zeros((len(X), self.m), dtype=DTYPE, device=self.device)
        for r0, r1, off, diag in self.blocks():
            if r0:
                out[:, :r0].addmm_(X[:, r0:r1], off)
            out[:, r0:r1].addmm_(X[:, r0:r1], diag[: r1 - r0, : r1 - r0])
        return out

    def left_t(self, Y: torch.Tensor) -> torch.Tensor:
        """Y Lᵀ for Y (q, m)."""
        out = torch.empty((len(Y), self.m), dtype=DTYPE, device=self.device)
        for r0, r1, off, diag in self.blocks():
            block = Y[:, r0:r1] @ diag[: r1 - r0, : r1 - r0].T
            if r0:
                block.addmm_(Y[:, :r0], off.T)
            out[:, r0:r1] = block
        return out

    def update(self, V: torch.Tensor, block: int = UPDATE_BLOCK) -> None:
        """Become the factor of L Lᵀ + V Vᵀ (V: m x k), in O(m² k): a block of b columns at a time,
        the orthogonal Q of an LQ factorisation of [L_jj V_j] (b x (b + k)) rotates the rows below,
        [L_ij V_i] Q, and what it leaves in V's columns carries on to the next block (the blocked
        form of the rank-1 update by rotations), the rows below a panel at a time."""
        V = V.clone()
        P = self.rows
        parts = list(self.blocks())
        for j in range(0, self.m, block):
            e = min(j + block, self.m)
            b, k = e - j, j // P
            r0, r1, _, diag = parts[k]
            jj, ee = j - r0, e - r0  # the columns j:e are in panel k's diagonal block
            Q, R = torch.linalg.qr(torch.cat([diag[jj:ee, jj:ee], V[j:e]], 1).T, mode="complete")
            sign = torch.where(R.diagonal() < 0, -1.0, 1.0).to(DTYPE)
            diag[jj:ee, jj:ee] = R[:b].T * sign
            below = [(diag[ee : r1 - r0, jj:ee], e, r1)] + [
                (off[:, j:e], a, z) for a, z, off, _ in parts[k + 1 :]
            ]
            for rows, a, z in below:
                if z > a:
                    rotated = torch.cat([rows, V[a:z]], 1) @ Q
                    rows.copy_(rotated[:, :b] * sign)
                    V[a:z] = rotated[:, b:]


class InducingGP(TrainingSet):
    """The projected-process posterior over a growing training set, with the interface of
    `ExactGP` (numpy in and out, torch inside): `add`, `remove`, `refactor`, `predict`,
    `covariance`, `n`, `X`, `y`.

    spacing_mm: the least distance between inducing points (see the module's docstring)."""

    def __init__(
        self,
        kernel: Kernel,
        noise_std: float,
        prior_mean: float = 0.0,
        device: str = "auto",
        spacing_mm: float = 4.0,
    ):
        if spacing_mm <= 0:
            raise ValueError(f"inducing spacing must be > 0 mm (got {spacing_mm})")
        super().__init__(kernel, noise_std, prior_mean, device)
        self.spacing_mm = float(spacing_mm)
        self._reach = kernel.reach_mm()
        self._reset()

    def _reset(self) -> None:
        """No data and no inducing points."""
        self._Z = torch.empty((0, 3), dtype=DTYPE, device=self.device)
        # the Cholesky factor of K_ZZ + jitter I, bordered as Z grows
        self._LZ = LowerTriangular(self.device)
        self._cells: dict[tuple[int, int, int], list[np.ndarray]] = {}  # inducing points by voxel
        self._X = torch.empty((0, 3), dtype=DTYPE, device=self.device)
        self._y = torch.empty(0, dtype=DTYPE, device=self.device)
        self._LB = LowerTriangular(self.device)  # the Cholesky factor of B = I + A Aᵀ
        self._c = torch.empty(0, dtype=DTYPE, device=self.device)  # A (y - m) / σ
        self._beta = self._c  # L_B⁻¹ c
        self._w: torch.Tensor | None = None  # Σ⁻¹ K_ZX (y - m) / σ² = L_Z⁻ᵀ L_B⁻ᵀ β

    # --- training set ---------------------------------------------------------------

    @property
    def m(self) -> int:
        """How many inducing points."""
        return len(self._Z)

    @property
    def Z(self) -> np.ndarray:
        return self._Z.cpu().numpy()

    def _solve_L(self, b: torch.Tensor) -> torch.Tensor:
        """L_Z⁻¹ b for b (M, k)."""
        return self._LZ.solve(b)

    def _solve_Lt(self, b: torch.Tensor) -> torch.Tensor:
        """L_Z⁻ᵀ b for b (M, k)."""
        return self._LZ.solve_t(b)

    def add(self, points, values, next_query=None) -> None:
        """Append points (m, 3) with targets (m,): those farther than the spacing from every
        inducing point become inducing points, then all of them add their share to B. next_query
        is accepted for `ExactGP`'s interface; a query here costs O(M²) whatever came before it."""
        Xn, yn = self._t(points).reshape(-1, 3), self._t(values).reshape(-1)
        if len(Xn) != len(yn):
            raise ValueError(f"points and values differ in length ({len(Xn)} != {len(yn)})")
        if len(Xn) == 0:
            return
        fresh = self._new_inducing(Xn.cpu().numpy())
        if len(fresh):
            self._grow(self._t(fresh))
        self._absorb(Xn, yn - self.prior_mean)
        self._X, self._y = torch.cat([self._X, Xn]), torch.cat([self._y, yn])
        self._beta = self._LB.solve(self._c.unsqueeze(1)).squeeze(1)
        self._w = None

    def remove(self, indices) -> None:
        """Drop training points by index; rebuilds from the rest (for the point filter)."""
        keep = np.ones(self.n, dtype=bool)
        keep[np.asarray(indices, dtype=np.int64)] = False
        X, y = self.X[keep], self.y[keep]
        self._reset()
        self.add(X, y)

    def refactor(self) -> None:
        """Rebuild everything from the training set (bounds the drift of the running sums)."""
        X, y = self.X, self.y
        self._reset()
        self.add(X, y)

    def _new_inducing(self, points: np.ndarray) -> np.ndarray:
        """The points that become inducing points (k, 3): each farther than the spacing from every
        inducing point before it, taken in the order the points came (a Poisson-disc subsample of
        the data). Inducing points are hashed by voxels of the spacing, so a point is checked
        against the 27 voxels round its own."""
        r, r2 = self.spacing_mm, self.spacing_mm**2
        keys = np.floor(points / r).astype(np.int64)
        kept: list[int] = []
        for j, key in enumerate(map(tuple, keys)):
            x = points[j]
            near = False
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for dz in (-1, 0, 1):
                        cell = self._cells.get((key[0] + dx, key[1] + dy, key[2] + dz))
                        if cell and any(float(((x - z) ** 2).sum()) <= r2 for z in cell):
                            near = True
                            break
                    if near:
                        break
                if near:
                    break
            if not near:
                self._cells.setdefault(key, []).append(x)
                kept.append(j)
        return points[kept]

    def _grow(self, Z2: torch.Tensor) -> None:
        """Append inducing points Z2 (M', 3): their rows of L_Z, B and c from the data so far.

        With L_Z = [[L11, 0], [L21, L22]] and A1 = L11⁻¹ K_1X / σ the rows B already has:
        A2 = L22⁻¹ (K_2X / σ - L21 A1), so with P = K_2X, T = K_1X Pᵀ, H = L11⁻¹ T / σ, E = A1 A1ᵀ:
            B21 = L22⁻¹ (Hᵀ / σ - L21 E),   c2 = L22⁻¹ (P e / σ² - L21 c1),
            B22 = I + L22⁻¹ (P Pᵀ / σ² - (Hᵀ L21ᵀ + L21 H) / σ + L21 E L21ᵀ) L22⁻ᵀ."""
        m1, m2, sigma = self.m, len(Z2), math.sqrt(self.noise_var)
        eye2 = torch.eye(m2, dtype=DTYPE, device=self.device)
        Z1 = self._Z
        L21t = self._solve_L(self.kernel(Z1, Z2))  # (M1, M')
        S22 = self.kernel(Z2, Z2)
        if m1:
            S22.addmm_(L21t.T, L21t, alpha=-1.0)
        S22.diagonal().add_(JITTER * self.kernel.variance)
        L22 = self._cholesky(S22, "adding inducing points", overwrite=True)
        del S22  # L22 may be its storage (factorised in place on the CPU)
        if m1 == 0:
            assert self.n == 0, "data without inducing points"
            self._border_LZ(Z2, L21t, L22)
            self._LB.identity(m2)  # B = I: no data yet
            self._c = torch.zeros(m2, dtype=DTYPE, device=self.device)
            return
        # The sums over the data: only the points within the kernel's reach of a new inducing point
        # (farther, k(z2, x) < 1e-14: below the sums' rounding), against the inducing points
        # within twice the reach (farther, every product is).
        e = self._y - self.prior_mean
        near = torch.cdist(self._X, Z2).min(1).values <= self._reach
        rows = torch.cdist(Z1, Z2).min(1).values <= 2 * self._reach
        Xn, en, Zr = self._X[near], e[near], Z1[rows]
        Tr = torch.zeros((len(Zr), m2), dtype=DTYPE, device=self.device)
        PPt = torch.zeros((m2, m2), dtype=DTYPE, device=self.device)
        Pe = torch.zeros(m2, dtype=DTYPE, device=self.device)
        step = max(1, GROWTH_CHUNK_ELEMENTS // (len(Zr) + m2))
        k_rows = self.kernel.against(Zr)
        for i in range(0, len(Xn), step):
            Xc = Xn[i : i + step]
            P = self.kernel(Z2, Xc)
            Tr.addmm_(k_rows(Xc), P.T)
            PPt.addmm_(P, P.T)
            Pe.addmv_(P, en[i : i + step])
        T = torch.zeros((m1, m2), dtype=DTYPE, device=self.device)
        T[rows] = Tr
        H = self._solve_L(T) / sigma  # (M1, M')
        # E L21ᵀ, E = B11 - I = A1 A1ᵀ: (M1, M'). As rows (L21 L_B) L_Bᵀ: MKL multiplies a
        # transposed M x M matrix into a few columns ten times slower than this on AMD (BENCHMARKS)
        EL = (self._LB.left_t(self._LB.left(L21t.T)) - L21t.T).T
        B21 = torch.linalg.solve_triangular(L22, H.T / sigma - EL.T, upper=False)
        inner = PPt / self.noise_var - (H.T @ L21t + L21t.T @ H) / sigma + L21t.T @ EL
        B22 = torch.linalg.solve_triangular(
            L22, torch.linalg.solve_triangular(L22, inner, upper=False).T, upper=False
        )
        B22 = 0.5 * (B22 + B22.T) + eye2
        c2 = torch.linalg.solve_triangular(
            L22, (Pe / self.noise_var - L21t.T @ self._c).unsqueeze(1), upper=False
        ).squeeze(1)
        # border L_B: [[L11, 0], [B21 L11⁻ᵀ, chol(B22 - L21 L21ᵀ)]]
        LB21 = self._LB.solve(B21.T).T
        B22.addmm_(LB21, LB21.T, alpha=-1.0)
        LB22 = self._cholesky(B22, "adding inducing points", overwrite=True)
        self._LB.border(LB21, LB22)
        self._c = torch.cat([self._c, c2])
        self._border_LZ(Z2, L21t, L22)

    def _border_LZ(self, Z2: torch.Tensor, L21t: torch.Tensor, L22: torch.Tensor) -> None:
        """Z += Z2 and L_Z = [[L11, 0], [L21, L22]]."""
        self._LZ.border(L21t.T, L22)
        self._Z = torch.cat([self._Z, Z2])

    def _absorb(self, Xn: torch.Tensor, en: torch.Tensor) -> None:
        """B += A_n A_nᵀ and c += A_n e_n / σ for new data (A_n = L_Z⁻¹ K_Zn / σ): a few points
        rotate L_B (O(M² m)); many (a checkpoint's training set) refactorise B = L_B L_Bᵀ + A_n
        A_nᵀ, built for the purpose and dropped."""
        sigma = math.sqrt(self.noise_var)
        if len(Xn) <= UPDATE_RANK_MAX:
            An = self._solve_L(self.kernel(self._Z, Xn)) / sigma
            self._c.addmv_(An, en / sigma)
            self._LB.update(An)
            return
        B = self._LB.gram()
        step = max(1, DATA_CHUNK_ELEMENTS // max(self.m, 1))
        for i in range(0, len(Xn), step):
            An = self._solve_L(self.kernel(self._Z, Xn[i : i + step])) / sigma
            B.addmm_(An, An.T)
            self._c.addmv_(An, en[i : i + step] / sigma)
        del An
        self._LB.assign(self._cholesky(B, "factorising the inducing points' B", overwrite=True))

    def _cholesky(self, A: torch.Tensor, doing: str, overwrite: bool = False) -> torch.Tensor:
        """The lower Cholesky factor of the symmetric A. overwrite: A is not needed after, and on
        the CPU the factor is computed in A's own storage (LAPACK's potrf through SciPy: torch's
        factorisation, even with out=A, holds a second square a while — 0.23 GB at M = 5,384)."""
        if overwrite and A.device.type == "cpu" and A.is_contiguous() and len(A):
            from scipy.linalg import LinAlgError, cholesky

            a = A.numpy().T  # A row-major is Aᵀ column-major: its upper factor is our lower one
            try:
                U = cholesky(a, lower=False, overwrite_a=True, check_finite=False)
            except LinAlgError:
                pass
            else:  # (the other triangle zeroed); written in place, as a column-major a allows
                if not np.shares_memory(U, a):
                    A.copy_(torch.from_numpy(U.T))
                return A
        else:
            L, info = torch.linalg.cholesky_ex(A)
            if int(info) == 0:
                return L
        raise GPError(
            f"{self.kernel!r}: a matrix of the inducing-point GP is not positive definite "
            f"while {doing} (M = {self.m}, spacing {self.spacing_mm:g} mm); raise "
            "gpis.inducing_spacing_mm or use gpis.solver = 'exact'"
        )

    @property
    def weights(self) -> torch.Tensor:
        """w = Σ⁻¹ K_ZX (y - m) / σ²: the mean is m + k(x, Z) w."""
        if self._w is None:
            v = self._LB.solve_t(self._beta.unsqueeze(1))
            self._w = self._solve_Lt(v).squeeze(1)
        return self._w

    # --- queries --------------------------------------------------------------------

    def predict(
        self, points, variance: bool = True, gradients: bool = False
    ) -> dict[str, np.ndarray]:
        """Posterior at query points (q, 3): 'mean' (q,), and as asked 'var' (q,), 'mean_grad'
        (q, 3), 'var_grad' (q, 3), as `ExactGP.predict`. Chunked so any q fits in memory."""
        Xq = self._t(points).reshape(-1, 3)
        return in_chunks(
            self._predict, Xq, max(1, QUERY_CHUNK_ELEMENTS // max(self.m, 1)), variance, gradients
        )

    def _predict(
        self, Xq: torch.Tensor, variance: bool, gradients: bool
    ) -> dict[str, torch.Tensor]:
        q = len(Xq)
        if self.n == 0:
            return prior_answer(self, q, variance, gradients)
        Z = self._Z
        K, G = self.kernel.with_gradient_factor(Xq, Z)  # (q, M)
        if variance and gradients and q <= FUSED_QUERY_MAX:
            # [k, ∂k/∂x, ∂k/∂y, ∂k/∂z] through L_Z then L_B: σ² = s - |a|² + |b|² and its gradient
            # -2 ∂aᵀa + 2 ∂bᵀb from the same two solves; the mean from bᵀβ
            dK = G.unsqueeze(0) * (Xq.T.unsqueeze(2) - Z.T.unsqueeze(1))  # (3, q, M)
            a = self._solve_L(torch.cat([K, dK.reshape(-1, len(Z))]).T)  # (M, 4q)
            b = self._LB.solve(a)
            mb = b.T @ self._beta
            aa = (a[:, q:].reshape(-1, 3, q) * a[:, :q].unsqueeze(1)).sum(0)  # (3, q)
            bb = (b[:, q:].reshape(-1, 3, q) * b[:, :q].unsqueeze(1)).sum(0)
            return {
                "mean": self.prior_mean + mb[:q],
                "mean_grad": mb[q:].reshape(3, q).T,
                "var": (
                    self.kernel.variance - (a[:, :q] ** 2).sum(0) + (b[:, :q] ** 2).sum(0)
                ).clamp_min_(0.0),
                "var_grad": (-2.0 * aa + 2.0 * bb).T,
            }
        w = self.weights
        out = {"mean": self.prior_mean + K @ w}
        if gradients:
            Gw = G * w  # d mean / dx = Σ_j g_j w_j (x - z_j)
            out["mean_grad"] = Xq * Gw.sum(1, keepdim=True) - Gw @ Z
        if variance:
            a = self._solve_L(K.T)  # (M, q)
            b = self._LB.solve(a)
            out["var"] = (self.kernel.variance - (a * a).sum(0) + (b * b).sum(0)).clamp_min_(0.0)
            if gradients:
                # ∇σ² = -2 ∇kᵀ v, v = K_ZZ⁻¹ k - Σ⁻¹ k = L_Z⁻ᵀ (a - L_B⁻ᵀ b)
                v = self._solve_Lt(a - self._LB.solve_t(b))
                Gv = G * v.T
                out["var_grad"] = -2.0 * (Xq * Gv.sum(1, keepdim=True) - Gv @ Z)
        return out

    def covariance(self, points) -> np.ndarray:
        """The joint posterior covariance of the latent function at points (q, 3): k(X*, X*) -
        aᵀa + bᵀb with a = L_Z⁻¹ k(Z, X*), b = L_B⁻¹ a; (q, q), numpy. O(M² q + M q²)."""
        Xq = self._t(points).reshape(-1, 3)
        prior = self.kernel(Xq, Xq)
        if self.n == 0:
            return prior.cpu().numpy()
        a = self._solve_L(self.kernel(self._Z, Xq))
        b = self._LB.solve(a)
        return (prior - a.T @ a + b.T @ b).cpu().numpy()

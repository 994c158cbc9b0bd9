"""Exact GP regression with incremental Cholesky updates, in torch float64 on CPU or CUDA.

Plain torch rather than gpytorch.ExactGP: gpytorch has no rank-m append of the Cholesky factor,
so every new batch of contacts would cost a refit (O(N³)); here it costs O(N² m). gpytorch's
kernels are the reference the tests compare ours with, and ExactGP is the benchmark baseline.

The factor of K + σ²I is held as a contiguous base block L0 (n0 x n0) plus a tail of the block
rows appended since (Bᵀ: t x n0, C: t x t lower triangular):

    L = [[L0, 0], [Bᵀ, C]]

Appending writes the new rows into a tail buffer sized for a whole tail; the tail is folded into the
base every `tail_limit` points. (A triangular solve on a strided view of one big preallocated buffer
copies it first, which cost more than the whole append.) A fold writes the new base into a spare
buffer kept from the fold before, so it costs one copy: a fresh n x n allocation is dearer (its
pages are faulted in and zeroed; figures in docs/decisions.md). It
copies the lower triangle only: above the diagonal the base (and the tail's C) hold stale memory,
which the triangular solves never read (torch.linalg.solve_triangular accesses one half of A). Past
SPARE_LIMIT_BYTES the spare is not kept: it would double the factor's memory where a fold is rare
beside an update.

A planner query (a few points, variance and gradients) solves L once for k and its three
derivatives together: the factor is read once instead of twice (L then Lᵀ), and the mean comes
from L⁻¹(y - m) so the weights K⁻¹(y - m) need no extra solve after an update. Where the caller
knows the point it will query next (the planner: the probe, right after an update), that solve
rides on the append's (`add(..., next_query=x)`): one pass over the factor serves both.
"""

from __future__ import annotations

import ctypes
import sys
from typing import Protocol

import numpy as np
import torch

from metrology.errors import MetrologyError
from metrology.gpis.kernels import Kernel

DTYPE = torch.float64
QUERY_CHUNK_ELEMENTS = (
    2_000_000  # q * N per chunk where variances are asked: 16 MB of float64 a working matrix
)
MEAN_CHUNK_ELEMENTS = (
    500_000  # ... and where only means (and gradients) are: 4 MB, which stay in cache
)
SPARE_LIMIT_BYTES = 512 * 2**20  # the spare fold buffer is kept up to this size (n ≈ 8000)
# a fold copies the base's lower triangle, and a refactorisation builds K, in bands of this many
# rows
FOLD_ROWS = 256
FUSED_QUERY_MAX = (
    16  # up to this many points, variance and gradients come from one solve with 4q columns
)


class GPError(MetrologyError):
    """The GP cannot be factorised or queried (not positive definite, no such device)."""


class GaussianProcess(Protocol):
    """What the models and extraction ask of a GP: `ExactGP` and the scalable
    `gpis.inducing.InducingGP` both provide it."""

    kernel: Kernel
    prior_mean: float
    noise_var: float
    device: torch.device

    @property
    def n(self) -> int: ...

    @property
    def X(self) -> np.ndarray: ...

    @property
    def y(self) -> np.ndarray: ...

    def add(self, points, values, next_query=None) -> None: ...

    def remove(self, indices) -> None: ...

    def predict(
        self, points, variance: bool = True, gradients: bool = False
    ) -> dict[str, np.ndarray]: ...

    def covariance(self, points) -> np.ndarray: ...


def return_freed_memory() -> None:
    """Give the C heap's free pages back to the system (glibc's malloc_trim) after a large GP's
    factors are dropped: blocks under glibc's mmap threshold (which rises as large blocks are freed)
    stay in its heap when freed, and the process's memory reads as if they were still held. A
    no-op where the C library has no malloc_trim."""
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc (musl, …): nothing to trim with
        pass


def resolve_device(name: str = "auto") -> torch.device:
    """'auto' picks CUDA when present, else the CPU; 'cuda' without a GPU is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise GPError("gpis.device = 'cuda' but torch sees no CUDA device (use 'auto' or 'cpu')")
    if name not in ("cpu", "cuda"):
        raise GPError(f"unknown device {name!r} (expected auto, cpu or cuda)")
    return torch.device(name)


def in_chunks(predict, Xq: torch.Tensor, chunk: int, variance: bool, gradients: bool):
    """predict(Xq, variance, gradients) a chunk of points at a time, as numpy. Each chunk's answers
    are copied into outputs allocated once, after the first chunk: kept one by one, the small
    answers lodged in the freed working matrices and split them, so glibc grew the heap for every
    next chunk (docs/decisions.md)."""
    if len(Xq) <= chunk:
        return {key: value.cpu().numpy() for key, value in predict(Xq, variance, gradients).items()}
    out: dict[str, torch.Tensor] = {}
    for i in range(0, len(Xq), chunk):
        for key, value in predict(Xq[i : i + chunk], variance, gradients).items():
            if key not in out:
                out[key] = value.new_empty((len(Xq), *value.shape[1:]))
            out[key][i : i + chunk] = value
    return {key: value.cpu().numpy() for key, value in out.items()}


def prior_answer(gp, q: int, variance: bool, gradients: bool) -> dict[str, torch.Tensor]:
    """What a GP with no data answers at q points: its prior mean and variance, zero gradients."""
    out = {"mean": torch.full((q,), gp.prior_mean, dtype=DTYPE, device=gp.device)}
    if variance:
        out["var"] = torch.full((q,), gp.kernel.variance, dtype=DTYPE, device=gp.device)
    if gradients:
        out["mean_grad"] = torch.zeros((q, 3), dtype=DTYPE, device=gp.device)
        if variance:
            out["var_grad"] = torch.zeros((q, 3), dtype=DTYPE, device=gp.device)
    return out


def _trsm(L: torch.Tensor, b: torch.Tensor, upper: bool = False) -> torch.Tensor:
    return torch.linalg.solve_triangular(L, b, upper=upper)


class TrainingSet:
    """What both GPs hold alike: the kernel, noise and prior mean, the device, and the training
    points X (n, 3) with their targets y as torch tensors there, numpy out."""

    def __init__(self, kernel: Kernel, noise_std: float, prior_mean: float, device: str):
        self.kernel = kernel
        self.noise_var = float(noise_std) ** 2
        self.prior_mean = float(prior_mean)
        self.device = resolve_device(device)
        self._X = torch.empty((0, 3), dtype=DTYPE, device=self.device)
        self._y = torch.empty(0, dtype=DTYPE, device=self.device)

    @property
    def n(self) -> int:
        return len(self._X)

    @property
    def X(self) -> np.ndarray:
        return self._X.cpu().numpy()

    @property
    def y(self) -> np.ndarray:
        return self._y.cpu().numpy()

    def _t(self, a) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a, dtype=np.float64), device=self.device)


class ExactGP(TrainingSet):
    """GP posterior over a growing training set; numpy in and out, torch inside.

    prior_mean is a constant m; targets y; noise σ_n; the kernel's variance is the prior variance.
    The factor is recomputed from scratch, to bound drift, once the points appended since the last
    factorisation outnumber both `refactor_every` and the points factorised then: past that size the
    set has doubled, so the O(N³) refactorisation costs O(N²) per appended point, like the appends
    (the drift it bounds and its cost: docs/decisions.md).
    """

    def __init__(
        self,
        kernel: Kernel,
        noise_std: float,
        prior_mean: float = 0.0,
        device: str = "auto",
        refactor_every: int = 16000,
        tail_limit: int = 512,
        spare_limit_bytes: int = SPARE_LIMIT_BYTES,
    ):
        super().__init__(kernel, noise_std, prior_mean, device)
        self.refactor_every = refactor_every
        self.tail_limit = tail_limit
        self.spare_limit_bytes = spare_limit_bytes
        empty = torch.empty(0, dtype=DTYPE, device=self.device)
        self._L0 = torch.empty((0, 0), dtype=DTYPE, device=self.device)
        self._Bt = torch.empty((0, 0), dtype=DTYPE, device=self.device)
        self._tail = self._Bt  # the buffer Bᵀ is the first rows of
        self._C = torch.empty((0, 0), dtype=DTYPE, device=self.device)
        self._ahead: tuple[torch.Tensor, torch.Tensor] | None = (
            None  # (next_query, L⁻¹ of its columns)
        )
        self._base = empty  # the flat buffer L0 is a view of
        self._spare = empty  # the flat buffer the next fold writes into
        self._z = empty  # L⁻¹ (y - m)
        self._alpha: torch.Tensor | None = None  # K⁻¹ (y - m), recomputed lazily
        self._since_refactor = 0
        self._factorised = 0  # points in the last factorisation from scratch

    # --- training set ---------------------------------------------------------------

    def add(self, points, values, next_query=None) -> None:
        """Append points (m, 3) with targets (m,); O(N² m).

        next_query (q <= FUSED_QUERY_MAX points, optional): where the caller will ask for the
        posterior with gradients next (the planner: the probe, right after an update). Their solve
        rides on the append's (the factor is read once for both), so that query then costs
        O(N m q) instead of a fresh O(N² q) solve.
        """
        Xn, yn = self._t(points).reshape(-1, 3), self._t(values).reshape(-1)
        if len(Xn) != len(yn):
            raise ValueError(f"points and values differ in length ({len(Xn)} != {len(yn)})")
        if len(Xn) == 0:
            return
        self._ahead = None
        if self.n == 0 or self._since_refactor + len(Xn) > max(
            self.refactor_every, self._factorised
        ):
            self._X, self._y = torch.cat([self._X, Xn]), torch.cat([self._y, yn])
            self.refactor()
            return
        n, m = self.n, len(Xn)
        ahead = None if next_query is None else self._t(next_query).reshape(-1, 3)
        if ahead is not None and len(ahead) > FUSED_QUERY_MAX:
            raise ValueError(
                f"next_query holds {len(ahead)} points; at most {FUSED_QUERY_MAX} ride on an update"
            )
        X = torch.cat([self._X, Xn])
        if ahead is None:
            K = self.kernel(Xn, X)  # (m, n + m): k(Xn, X), then k(Xn, Xn)
            B = self._solve_L(K[:, :n].T)  # L⁻¹ k(X, Xn): (n, m)
        else:  # one kernel evaluation for the new points and the query
            K, G = self.kernel.with_gradient_factor(torch.cat([Xn, ahead]), X)  # (m + q, n + m)
            Q = self._query_rows(ahead, X, K[m:], G[m:])  # (4q, n + m)
            solved = self._solve_L(torch.cat([K[:m, :n], Q[:, :n]]).T)
            B, V = solved[:, :m], solved[:, m:]
        S = K[:m, n:] + self.noise_var * torch.eye(m, dtype=DTYPE, device=self.device) - B.T @ B
        Cn = self._cholesky(S, "appending points")
        zn = _trsm(Cn, (yn - self.prior_mean - B.T @ self._z).unsqueeze(1)).squeeze(1)
        n0, t = len(self._L0), len(self._C)
        # The new block row [Bᵀ | Cn] splits at n0 into the tail's Bᵀ and its C.
        if len(self._tail) < t + m:  # the tail's rows live in a buffer sized for a whole tail
            grown = torch.empty(
                (max(t + m, self.tail_limit + 64), n0), dtype=DTYPE, device=self.device
            )
            grown[:t] = self._Bt
            self._tail = grown
        self._tail[t : t + m] = B[:n0].T
        self._Bt = self._tail[: t + m]
        C = torch.empty(
            (t + m, t + m), dtype=DTYPE, device=self.device
        )  # above the diagonal: never read
        C[:t, :t], C[t:, :t], C[t:, t:] = self._C, B[n0:].T, Cn
        self._C = C
        self._X, self._y, self._z = X, torch.cat([self._y, yn]), torch.cat([self._z, zn])
        self._since_refactor += m
        self._alpha = None
        if ahead is not None:  # L⁻¹ of the query's columns, extended by the new rows
            self._ahead = (ahead, torch.cat([V, _trsm(Cn, Q[:, n:].T - B.T @ V)]))
        if len(self._C) > self.tail_limit:
            self._fold_tail()

    def remove(self, indices) -> None:
        """Drop training points by index; refactorises the rest (O(N³), for the point filter)."""
        keep = np.ones(self.n, dtype=bool)
        keep[np.asarray(indices, dtype=np.int64)] = False
        mask = torch.as_tensor(keep, device=self.device)
        self._X, self._y = self._X[mask], self._y[mask]
        self.refactor()

    def refactor(self) -> None:
        """Factorise K + σ²I from scratch, in one n x n buffer.

        K is built a band of columns at a time into a column-major buffer and factorised in place,
        so the peak is the factor plus a band, not three n x n matrices (K, σ²I and their sum, then
        the factor beside K). The result is the
        same to the bit: each column is what k(X, X) computes for it, and the factorisation reads
        the lower triangle, as it did of the row-major K it copied."""
        n = self.n
        buffer = torch.empty(n * n, dtype=DTYPE, device=self.device)
        K = buffer.view(n, n).T  # column-major: K[:, j] is contiguous
        for c0 in range(0, n, FOLD_ROWS):
            K.T[c0 : c0 + FOLD_ROWS] = self.kernel(self._X, self._X[c0 : c0 + FOLD_ROWS]).T
        K.diagonal().add_(self.noise_var)
        self._L0 = self._cholesky(K, "factorising the training set", in_place=True)
        self._base = buffer
        self._Bt = self._tail = torch.empty((0, n), dtype=DTYPE, device=self.device)
        self._C = torch.empty((0, 0), dtype=DTYPE, device=self.device)
        self._ahead = None
        self._z = (
            _trsm(self._L0, (self._y - self.prior_mean).unsqueeze(1)).squeeze(1) if n else self._y
        )
        self._since_refactor, self._factorised = 0, n
        self._alpha = None

    def _fold_tail(self) -> None:
        n0, n = len(self._L0), self.n
        if self._spare.numel() < n * n:  # room for two more folds before the next allocation
            cap = n + 2 * (self.tail_limit + 32)
            self._spare = torch.empty(cap * cap, dtype=DTYPE, device=self.device)
        L = self._spare[: n * n].view(n, n)
        for r0 in range(0, n0, FOLD_ROWS):  # the lower triangle only, a band of rows at a time
            r1 = min(r0 + FOLD_ROWS, n0)
            L[r0:r1, :r1] = self._L0[r0:r1, :r1]
        L[n0:, :n0], L[n0:, n0:] = self._Bt, self._C
        self._L0, self._base, self._spare = L, self._spare, self._base
        if self._spare.numel() * self._spare.element_size() > self.spare_limit_bytes:
            self._spare = self._spare.new_empty(
                0
            )  # large factors: a fold is rare next to an update's cost
        self._Bt = self._tail = torch.empty((0, n), dtype=DTYPE, device=self.device)
        self._C = torch.empty((0, 0), dtype=DTYPE, device=self.device)

    def _solve_L(self, b: torch.Tensor) -> torch.Tensor:
        """L⁻¹ b for b (n, k), forward substitution through base and tail."""
        n0 = len(self._L0)
        x0 = _trsm(self._L0, b[:n0])
        if not len(self._C):
            return x0
        return torch.cat([x0, _trsm(self._C, b[n0:] - self._Bt @ x0)])

    def _solve_Lt(self, b: torch.Tensor) -> torch.Tensor:
        """L⁻ᵀ b for b (n, k)."""
        n0 = len(self._L0)
        if not len(self._C):
            return _trsm(self._L0.T, b, upper=True)
        xt = _trsm(self._C.T, b[n0:], upper=True)
        return torch.cat([_trsm(self._L0.T, b[:n0] - self._Bt.T @ xt, upper=True), xt])

    def _cholesky(self, A: torch.Tensor, doing: str, in_place: bool = False) -> torch.Tensor:
        """The lower Cholesky factor of A; in_place (A column-major) overwrites A with it (torch's
        out= path copies A into L, which for L = A is nothing, on CPU and CUDA alike, then
        factorises L)."""
        if in_place:
            L, info = torch.linalg.cholesky_ex(
                A, out=(A, torch.empty((), dtype=torch.int32, device=A.device))
            )
        else:
            L, info = torch.linalg.cholesky_ex(A)
        if int(info) != 0:
            raise GPError(
                f"{self.kernel!r}: the kernel matrix is not positive definite while {doing} (noise "
                f"σ_n = {self.noise_var**0.5:g}); raise gpis.noise_std or change the kernel"
            )
        return L

    @property
    def alpha(self) -> torch.Tensor:
        if self._alpha is None:
            self._alpha = self._solve_Lt(self._z.unsqueeze(1)).squeeze(1)
        return self._alpha

    # --- queries --------------------------------------------------------------------

    def predict(
        self, points, variance: bool = True, gradients: bool = False
    ) -> dict[str, np.ndarray]:
        """Posterior at query points (q, 3): 'mean' (q,), and as asked 'var' (q,),
        'mean_grad' (q, 3), 'var_grad' (q, 3). Chunked so any q fits in memory."""
        Xq = self._t(points).reshape(-1, 3)
        # A variance chunk solves the factor for its columns: fewer, wider chunks read it less
        # often. A mean chunk is a few elementwise passes over (chunk, N) matrices, which at 4 MB
        # stay in cache (docs/decisions.md).
        chunk = max(
            1, (QUERY_CHUNK_ELEMENTS if variance else MEAN_CHUNK_ELEMENTS) // max(self.n, 1)
        )
        return in_chunks(self._predict, Xq, chunk, variance, gradients)

    def _predict(
        self, Xq: torch.Tensor, variance: bool, gradients: bool
    ) -> dict[str, torch.Tensor]:
        q = len(Xq)
        if self.n == 0:
            return prior_answer(self, q, variance, gradients)
        if gradients and self._ahead is not None and torch.equal(self._ahead[0], Xq):
            return self._from_solved(self._ahead[1], q, variance)
        if variance and gradients and q <= FUSED_QUERY_MAX:
            return self._from_solved(self._solve_L(self._query_rows(Xq, self._X).T), q, variance)
        X = self._X
        K, G = self.kernel.with_gradient_factor(Xq, X)  # (q, N)
        out = {"mean": self.prior_mean + K @ self.alpha}
        if gradients:
            Ga = G * self.alpha  # d mean / dx = Σ_j g_j α_j (x - x_j)
            out["mean_grad"] = Xq * Ga.sum(1, keepdim=True) - Ga @ X
        if variance:
            V = self._solve_L(K.T)  # L⁻¹ k_x: (N, q)
            out["var"] = (self.kernel.variance - (V * V).sum(0)).clamp_min_(0.0)
            if gradients:
                Gw = G * self._solve_Lt(V).T  # K⁻¹ k_x; d var / dx = -2 Σ_j g_j w_j (x - x_j)
                out["var_grad"] = -2.0 * (Xq * Gw.sum(1, keepdim=True) - Gw @ X)
        return out

    def covariance(self, points) -> np.ndarray:
        """The joint posterior covariance of the latent function at points (q, 3): k(X*, X*) - VᵀV
        with V = L⁻¹ k(X, X*); (q, q), numpy. O(N² q + N q²): for a few thousand points."""
        Xq = self._t(points).reshape(-1, 3)
        prior = self.kernel(Xq, Xq)
        if self.n == 0:
            return prior.cpu().numpy()
        V = self._solve_L(self.kernel(Xq, self._X).T)  # (N, q)
        return torch.addmm(prior, V.T, V, alpha=-1.0).cpu().numpy()

    def _query_rows(
        self,
        Xq: torch.Tensor,
        X: torch.Tensor,
        K: torch.Tensor | None = None,
        G: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """[k; ∂k/∂x; ∂k/∂y; ∂k/∂z] of a few query points against X: (4q, len(X)). K, G: the kernel
        and its gradient factor of Xq against X, where the caller has them already."""
        if K is None or G is None:
            K, G = self.kernel.with_gradient_factor(Xq, X)  # (q, N)
        dK = G.unsqueeze(0) * (Xq.T.unsqueeze(2) - X.T.unsqueeze(1))  # (3, q, N): ∂k/∂x_a
        return torch.cat([K, dK.reshape(-1, len(X))])

    def _from_solved(self, S: torch.Tensor, q: int, variance: bool) -> dict[str, torch.Tensor]:
        """Mean, variance and both gradients of q points from S = L⁻¹ [k, ∂k/∂x, ∂k/∂y, ∂k/∂z]:
        μ = m + (L⁻¹k)ᵀ z, ∇μ = (L⁻¹∇k)ᵀ z, σ² = s - |L⁻¹k|², ∇σ² = -2 (L⁻¹∇k)ᵀ (L⁻¹k)."""
        M = S.T @ torch.cat(
            [self._z.unsqueeze(1), S[:, :q]], 1
        )  # (4q, 1 + q): one product for all four
        out = {"mean": self.prior_mean + M[:q, 0], "mean_grad": M[q:, 0].reshape(3, q).T}
        if variance:
            P = M[:, 1:]  # P[j, p] = Σ_n S[n, j] (L⁻¹k)[n, p]: the diagonals are what is wanted
            out["var"] = (self.kernel.variance - P[:q].diagonal()).clamp_min_(0.0)
            out["var_grad"] = -2.0 * P[q:].reshape(3, q, q).diagonal(dim1=1, dim2=2).T
        return out

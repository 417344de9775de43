"""The adhesion Jacobian GP and its Coupled-mode confidence gate (§IV-B).

Implements the paper's non-parametric coupling model:

* a sliding window of the N_J most recent Coupled-gated pairs (Δg_k, Δp_k)
  gives the local estimate Ĵ_adh,t = ΔP_t ΔG_t^† (``local_jacobian_estimate``),
  paired with the tissue configuration g_t;
* every element J_adh,ij(g) is an independent GP with zero prior mean and a
  squared-exponential kernel over g (eq. jacobian_gp), conditioned on those
  pairs (eq. gp_posterior);
* Σ^GP_p = Cov[J_adh(g) Δg | D_t], the GP term of eq. (L=1).

Two backends share one set of hyperparameters and agree to 1e-9 in float64
(a test): ``numpy`` (the default; a cached Cholesky inverse, ~10 µs per
prediction, what the controller uses every cycle) and ``gpytorch`` (the
reference and user-facing model, :meth:`AdhesionJacobianGP.gpytorch_model`,
also the one used to fit hyperparameters).

Departures and choices (documented):

* **Shared hyperparameters.** All n_p·n_g element GPs share one length scale,
  signal variance and noise. They stay independent GPs (independent priors
  and targets), but the training inputs are shared, so one Cholesky factor
  serves every element and the posterior *variance* is the same for all
  elements. In GPyTorch this is one ``ExactGP`` batched over the elements
  (batch_shape = n_p·n_g, inputs expanded without copying) whose kernel and
  likelihood have no batch shape, i.e. tied hyperparameters.
* **Pseudo-inverse.** Ĵ uses a truncated pseudo-inverse: singular values of
  ΔG below ``pinv_rcond``·σ_max are dropped (default 1e-3), so near-null
  directions of the window (no excitation, noise only) do not inject huge
  entries; in unexcited directions Ĵ is the minimum-norm (zero) solution.
  With N_J = 10 < n_g the window is always rank deficient: this is the
  paper's ΔP ΔG^†, not a regulariser of ours. A window with no proxy motion
  (σ_max ≤ 1e-9 mm) yields no training point.
* **When a training point is formed.** Each admitted pair enters the window;
  once it holds ``min_pairs`` pairs (default N_J, the full window) every new
  pair produces a training point (g of the newest pair, vec Ĵ).
* **Bounded training set** (``max_train``, default 50; None keeps every
  point, the paper's 𝒟_t). ``eviction="redundant"``
  (default): when full, of the two training inputs closest to each other the
  older is dropped — the newest estimate replaces a stale one at the same
  configuration, while coverage of distinct configurations is kept.
  ``eviction="oldest"``: first in, first out.
* **Noise.** The likelihood noise is the variance of Ĵ's elements around
  J_adh(g) (dimensionless²); the returned variances are those of the latent
  J_adh,ij(g) (eq. gp_posterior), without that noise.
"""

from __future__ import annotations

import math
import warnings
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cadet_ppl.config import MAX_GP_OUTPUTSCALE
from cadet_ppl.likelihood import gp_predictive_cov

__all__ = [
    "AdhesionJacobianGP",
    "CoupledGate",
    "GPHyperparameters",
    "default_lengthscale",
    "local_jacobian_estimate",
]

Array = NDArray[np.float64]

DEFAULT_LENGTHSCALE_PER_POINT_MM = 10.0
"""Length scale per 2-D feature point (mm): moving every feature point by 10 mm
lowers the kernel correlation to e^{-1/2}. The kernel's length scale over the
n_g-vector g is this times sqrt(n_g / 2)."""
DEFAULT_OUTPUTSCALE = 0.25
"""Prior variance of each Jacobian element (mm/mm)²: a prior standard deviation
of 0.5, i.e. transmission ratios up to about one spread over a few proxy
coordinates."""
DEFAULT_NOISE = 1e-2
"""Variance of the local estimates Ĵ_ij around J_adh,ij(g): standard deviation 0.1."""
BACKENDS = ("numpy", "gpytorch")
EVICTIONS = ("redundant", "oldest")
_MIN_EXCITATION_MM = 1e-9


def default_lengthscale(n_g: int) -> float:
    """The default SE length scale (mm) over g for n_g proxy coordinates."""
    return DEFAULT_LENGTHSCALE_PER_POINT_MM * math.sqrt(max(n_g / 2.0, 1.0))


MIN_LENGTHSCALE_MM = 1e-6
"""Smallest GP length scale accepted (mm)."""
MIN_NOISE = 5e-13
"""Smallest noise variance accepted: about GPyTorch's GreaterThan(1e-12) on the noise
(with room for a fitted value read back in float32), below which K is singular."""


def _positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r}: expected a finite number > 0") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name}={value!r}: expected a finite number > 0")
    return v


def _int_at_least(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name}={value!r}: expected an integer >= {low}")
    return int(value)


def _vector(name: str, x: Any, n: int, sym: str) -> Array:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({sym}={n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite values (got NaN or inf)")
    return a


@dataclass(frozen=True)
class GPHyperparameters:
    """Shared hyperparameters of the element GPs (eq. jacobian_gp).

    Attributes:
        lengthscale: ℓ (mm) of k(g, g') = s² exp(−‖g − g'‖² / (2ℓ²)).
        outputscale: s², prior variance of each element (mm/mm)².
        noise: σ², variance of the local estimates Ĵ_ij around J_adh,ij(g).
    """

    lengthscale: float
    outputscale: float = DEFAULT_OUTPUTSCALE
    noise: float = DEFAULT_NOISE

    def __post_init__(self) -> None:
        for name in ("lengthscale", "outputscale", "noise"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        for name, lo, hi, why in (
            ("lengthscale", MIN_LENGTHSCALE_MM, math.inf, "1/ℓ² overflows far below it"),
            ("noise", MIN_NOISE, math.inf, "the GPyTorch backend's constraint"),
            ("outputscale", 0.0, MAX_GP_OUTPUTSCALE, "the kernel matrix overflows far above it"),
        ):
            v = getattr(self, name)
            if not lo <= v <= hi:
                limits = f"at least {lo:g}" if hi == math.inf else f"in (0, {hi:g}]"
                raise ValueError(f"{name}={v!r}: expected a value {limits} ({why})")


class CoupledGate:
    """The Coupled-mode confidence gate of §IV-B (Algorithm 1, lines 20–21).

    Counts consecutive updates with b(τ=1) > β_GP (the n_GP counter: +1 when the
    condition holds, reset to 0 otherwise); an observation is admitted to the
    GP when the counter has reached N_GP. Paper values: β_GP = 0.85, N_GP = 5.
    """

    __slots__ = ("beta", "n_required", "count")

    def __init__(self, beta: float = 0.85, n_required: int = 5) -> None:
        b = float(beta) if isinstance(beta, (int, float, np.floating)) else float("nan")
        if not (0.0 < b < 1.0):
            raise ValueError(f"beta={beta!r}: expected a number in the open interval (0, 1)")
        self.beta = b
        self.n_required = _int_at_least("n_required", n_required, 1)
        self.count = 0

    def update(self, b1: float) -> bool:
        """Register one belief update with b(τ=1) = ``b1``; True when the gate admits it."""
        v = float(b1)
        if not (math.isfinite(v) and 0.0 <= v <= 1.0 + 1e-12):
            raise ValueError(f"b1={b1!r}: expected the Coupled belief, a number in [0, 1]")
        self.count = self.count + 1 if v > self.beta else 0
        return self.count >= self.n_required

    @property
    def is_open(self) -> bool:
        """True while the last update admitted its observation."""
        return self.count >= self.n_required

    def reset(self) -> None:
        """n_GP ← 0."""
        self.count = 0


DEFAULT_PINV_ATOL_MM = 1.0
"""Absolute singular-value cut-off of ΔG^† (mm). A window of N_J = 10 pure
tracking-noise responses (0.1 mm per coordinate, n_g = 12) has singular values
of about √2·0.1·(√N_J + √n_g) ≈ 1 mm: directions below this carry noise, not
motion, and inverting them turns Δp noise into large spurious Jacobian entries
(measured: after a settled phase the GP mean predicted 1.6 mm of target motion
for 0.4 mm observed, flipping a coupled belief to decoupled in one cycle)."""


def local_jacobian_estimate(
    dG: Array, dP: Array, rcond: float = 1e-3, atol: float = DEFAULT_PINV_ATOL_MM
) -> Array | None:
    """Ĵ_adh = ΔP ΔG^† from a window of pairs (§IV-B).

    Args:
        dG: (N, n_g) proxy responses Δg_k, one per row (ΔG = dGᵀ).
        dP: (N, n_p) target responses Δp_k.
        rcond: singular values of ΔG below ``rcond``·σ_max are truncated.
        atol: singular values below ``atol`` (mm) are truncated too (noise floor;
            a departure from the plain ΔG^†, see :data:`DEFAULT_PINV_ATOL_MM`).

    Returns:
        (n_p, n_g) estimate, or None when the window has no proxy motion above
        the noise floor.
    """
    U, s, Vt = np.linalg.svd(dG.T, full_matrices=False)  # ΔG = U diag(s) Vt
    if s.size == 0 or s[0] <= max(_MIN_EXCITATION_MM, atol):
        return None
    keep = s > max(rcond * s[0], atol)
    # ΔG^† = Vtᵀ diag(1/s) Uᵀ over the kept singular values
    pinv = (Vt[keep].T / s[keep]) @ U[:, keep].T  # (N, n_g)
    return dP.T @ pinv


_MODEL_CLASS: Any = None


def _import_gpytorch() -> tuple[Any, Any]:
    # linear_operator's import-time torch.jit.script DeprecationWarning is
    # third-party chatter that nothing here can act on.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import gpytorch
        import torch
    return torch, gpytorch


def _model_class() -> Any:
    """The GPyTorch model: zero mean, scaled RBF kernel, batched over elements."""
    global _MODEL_CLASS
    if _MODEL_CLASS is None:
        _, gpytorch = _import_gpytorch()

        class JacobianElementsGP(gpytorch.models.ExactGP):  # type: ignore[name-defined]
            """n_p·n_g independent element GPs as one ExactGP with tied hyperparameters."""

            def __init__(self, train_x: Any, train_y: Any, likelihood: Any) -> None:
                super().__init__(train_x, train_y, likelihood)
                self.mean_module = gpytorch.means.ZeroMean()
                self.covar_module = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel())

            def forward(self, x: Any) -> Any:
                return gpytorch.distributions.MultivariateNormal(
                    self.mean_module(x), self.covar_module(x)
                )

        _MODEL_CLASS = JacobianElementsGP
    return _MODEL_CLASS


class AdhesionJacobianGP:
    """GP model of the adhesion Jacobian J_adh(g) (eqs. jacobian_gp, gp_posterior).

    Args:
        n_g: proxy-state dimension (flattened 2-D feature points).
        n_p: target-state dimension.
        window: N_J, the sliding window of gated pairs (paper: 10).
        max_train: bound on the number of GP training points (None: unbounded).
        lengthscale: SE length scale over g (mm); None gives
            :func:`default_lengthscale` (10 mm per feature point).
        outputscale: prior variance s² of each element.
        noise: variance σ² of the local estimates Ĵ_ij.
        backend: ``numpy`` (default, per-cycle) or ``gpytorch`` (reference).
        min_pairs: pairs in the window before a Ĵ is formed (default ``window``).
        eviction: ``redundant`` (default) or ``oldest``; see the module docstring.
        pinv_rcond: relative singular-value cut-off of ΔG^†.
        pinv_atol: absolute singular-value cut-off of ΔG^† (mm); with it and
            ``pinv_rcond`` both 0 ΔG^† is the paper's plain pseudo-inverse.
    """

    def __init__(
        self,
        n_g: int,
        n_p: int,
        *,
        window: int = 10,
        max_train: int | None = 50,
        lengthscale: float | None = None,
        outputscale: float = DEFAULT_OUTPUTSCALE,
        noise: float = DEFAULT_NOISE,
        backend: str = "numpy",
        min_pairs: int | None = None,
        eviction: str = "redundant",
        pinv_rcond: float = 1e-3,
        pinv_atol: float = DEFAULT_PINV_ATOL_MM,
    ) -> None:
        self.n_g = _int_at_least("n_g", n_g, 1)
        self.n_p = _int_at_least("n_p", n_p, 1)
        self.window = _int_at_least("window", window, 1)
        self.max_train = None if max_train is None else _int_at_least("max_train", max_train, 1)
        mp = self.window if min_pairs is None else _int_at_least("min_pairs", min_pairs, 1)
        if mp > self.window:
            raise ValueError(f"min_pairs={min_pairs!r}: expected an integer in [1, window]")
        self.min_pairs = mp
        if backend not in BACKENDS:
            raise ValueError(f"backend={backend!r}: expected one of {', '.join(BACKENDS)}")
        self.backend = backend
        if eviction not in EVICTIONS:
            raise ValueError(f"eviction={eviction!r}: expected one of {', '.join(EVICTIONS)}")
        self.eviction = eviction
        rc = float(pinv_rcond)
        if not (0.0 <= rc < 1.0):
            raise ValueError(f"pinv_rcond={pinv_rcond!r}: expected a number in [0, 1)")
        self.pinv_rcond = rc
        if not (float(pinv_atol) >= 0.0 and math.isfinite(float(pinv_atol))):
            raise ValueError(f"pinv_atol={pinv_atol!r}: expected a finite number >= 0 (mm)")
        self.pinv_atol = float(pinv_atol)
        ls = default_lengthscale(self.n_g) if lengthscale is None else lengthscale
        self.hyperparameters = GPHyperparameters(ls, outputscale, noise)
        self.reset()

    # ------------------------------------------------------------------ data
    def reset(self) -> None:
        """Forget the window and every training point."""
        self._win_g: deque[Array] = deque(maxlen=self.window)
        self._win_dg: deque[Array] = deque(maxlen=self.window)
        self._win_dp: deque[Array] = deque(maxlen=self.window)
        self._X = np.empty((0, self.n_g))
        self._Y = np.empty((0, self.n_p * self.n_g))
        self._age = np.empty(0, dtype=np.int64)
        self._n_added = 0
        self._dirty = True
        self._last_query: tuple[bytes, tuple[Array, Array]] | None = None
        self._torch_model: Any = None

    @property
    def n_train(self) -> int:
        """Number of GP training points |D_t|."""
        return int(self._X.shape[0])

    @property
    def n_window(self) -> int:
        """Number of pairs in the sliding window."""
        return len(self._win_dg)

    @property
    def training_data(self) -> tuple[Array, Array]:
        """Copies of the inputs g_k (N, n_g) and estimates Ĵ_k (N, n_p, n_g)."""
        return self._X.copy(), self._Y.reshape(-1, self.n_p, self.n_g).copy()

    def add_pair(self, g: Array, dg: Array, dp: Array) -> bool:
        """Admit one gated pair; True when it produced a new training point.

        Args:
            g: (n_g,) configuration g_k at which the response was taken (mm).
            dg: (n_g,) proxy response Δg_k (mm).
            dp: (n_p,) target response Δp_k (mm).
        """
        g = _vector("g", g, self.n_g, "n_g")
        dg = _vector("dg", dg, self.n_g, "n_g")
        dp = _vector("dp", dp, self.n_p, "n_p")
        self._win_g.append(g.copy())
        self._win_dg.append(dg.copy())
        self._win_dp.append(dp.copy())
        if len(self._win_dg) < self.min_pairs:
            return False
        J = local_jacobian_estimate(
            np.array(self._win_dg), np.array(self._win_dp), self.pinv_rcond, self.pinv_atol
        )
        if J is None:
            return False
        self._add_training_point(g, J.ravel())
        return True

    def observe(self, gate: CoupledGate, b1: float, g: Array, dg: Array, dp: Array) -> bool:
        """``gate.update(b1)`` and, when it admits, :meth:`add_pair`; True if admitted."""
        if gate.update(b1):
            self.add_pair(g, dg, dp)
            return True
        return False

    def seed(self, pairs: Iterable[tuple[Array, Array, Array]]) -> int:
        """Add (g, Δg, Δp) triples in order (Algorithm 1, line 18); returns points added."""
        return sum(bool(self.add_pair(g, dg, dp)) for g, dg, dp in pairs)

    def _add_training_point(self, x: Array, y: Array) -> None:
        self._X = np.vstack([self._X, x[None]])
        self._Y = np.vstack([self._Y, y[None]])
        self._age = np.append(self._age, self._n_added)
        self._n_added += 1
        if self.max_train is not None and self._X.shape[0] > self.max_train:
            drop = self._victim()
            keep = np.arange(self._X.shape[0]) != drop
            self._X, self._Y, self._age = self._X[keep], self._Y[keep], self._age[keep]
        self._dirty = True
        self._torch_model = None

    def _victim(self) -> int:
        if self.eviction == "oldest" or self._X.shape[0] < 2:
            return int(np.argmin(self._age))
        sq = np.sum(self._X**2, axis=1)
        d2 = sq[:, None] + sq[None, :] - 2.0 * self._X @ self._X.T
        np.fill_diagonal(d2, np.inf)
        i, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
        return int(i if self._age[i] < self._age[j] else j)

    # ---------------------------------------------------------- hyperparameters
    def set_hyperparameters(self, hp: GPHyperparameters) -> None:
        """Replace the shared hyperparameters (both backends)."""
        if not isinstance(hp, GPHyperparameters):
            raise ValueError(f"hp: expected a GPHyperparameters, got {type(hp).__name__}")
        self.hyperparameters = hp
        self._dirty = True
        self._torch_model = None

    def fit_hyperparameters(self, steps: int = 50, lr: float = 0.05) -> GPHyperparameters:
        """A few Adam steps on the summed exact marginal likelihood (GPyTorch).

        Off by default: the controller keeps the documented defaults unless it
        calls this. Needs at least two training points; returns (and installs)
        the fitted hyperparameters.
        """
        steps = _int_at_least("steps", steps, 1)
        lr = _positive("lr", lr)
        if self.n_train < 2:
            raise ValueError(f"n_train={self.n_train}: fitting needs at least 2 training points")
        torch, gpytorch = _import_gpytorch()
        model = self.gpytorch_model()
        model.train()
        model.likelihood.train()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(model.likelihood, model)
        opt = torch.optim.Adam(model.parameters(), lr=lr)
        x, y = model.train_inputs[0], model.train_targets
        for _ in range(steps):
            opt.zero_grad()
            loss = -mll(model(x), y).sum()
            loss.backward()
            opt.step()
        hp = GPHyperparameters(
            float(model.covar_module.base_kernel.lengthscale.item()),
            float(model.covar_module.outputscale.item()),
            float(model.likelihood.noise.item()),
        )
        self.set_hyperparameters(hp)
        return hp

    # ------------------------------------------------------------- posterior
    def _kernel(self, A: Array, B: Array, exact: bool = False) -> Array:
        """k(A, B). ``exact``: squared distances from the differences (slower), where
        ‖a‖² + ‖b‖² − 2a·b cancels (inputs far from the origin)."""
        hp = self.hyperparameters
        if exact:
            d2 = np.sum((A[:, None, :] - B[None, :, :]) ** 2, axis=-1)
        else:
            d2 = np.sum(A**2, 1)[:, None] + np.sum(B**2, 1)[None, :] - 2.0 * A @ B.T
        return hp.outputscale * np.exp(-0.5 * np.maximum(d2, 0.0) / hp.lengthscale**2)

    def _factorise(self) -> None:
        from scipy.linalg import solve_triangular

        hp = self.hyperparameters
        K = self._kernel(self._X, self._X) + hp.noise * np.eye(self.n_train)
        try:
            L = np.linalg.cholesky(K)
        except np.linalg.LinAlgError:  # cancellation far from the origin: exact distances
            L = np.linalg.cholesky(
                self._kernel(self._X, self._X, exact=True) + hp.noise * np.eye(self.n_train)
            )
        self._Linv = solve_triangular(L, np.eye(self.n_train), lower=True)
        self._alpha = self._Linv.T @ (self._Linv @ self._Y)  # K⁻¹ Y, (N, n_p·n_g)
        self._half_inv_l2 = 0.5 / hp.lengthscale**2
        self._dirty = False
        self._last_query = None

    def predict(self, g: Array, *, backend: str | None = None) -> tuple[Array, Array]:
        """Posterior mean μ_t(g) and element variances σ²_ij,t(g) (eq. gp_posterior).

        .. math::

            \\mu_{ij}(g) = k_*^\\top (K + \\sigma^2 I)^{-1} \\hat J_{ij},\\qquad
            \\sigma^2_{ij}(g) = s^2 - k_*^\\top (K + \\sigma^2 I)^{-1} k_*

        with k_* = k(X, g). With no training data: μ = 0 and σ² = s² (the prior).

        Args:
            g: (n_g,) configuration (mm).
            backend: override the instance's backend for this call.

        Returns:
            mu_J (n_p, n_g) and var_J (n_p, n_g).
        """
        g = _vector("g", g, self.n_g, "n_g")
        be = self.backend if backend is None else backend
        if be not in BACKENDS:
            raise ValueError(f"backend={backend!r}: expected one of {', '.join(BACKENDS)}")
        hp = self.hyperparameters
        shape = (self.n_p, self.n_g)
        if self.n_train == 0:
            return np.zeros(shape), np.full(shape, hp.outputscale)
        if be == "gpytorch":
            return self._predict_gpytorch(g)
        if self._dirty:
            self._factorise()
        key = g.tobytes()
        if self._last_query is not None and self._last_query[0] == key:
            mean, var_arr = self._last_query[1]
            return mean.copy(), var_arr.copy()
        d = self._X - g
        k = hp.outputscale * np.exp(-self._half_inv_l2 * np.einsum("ij,ij->i", d, d))
        mean = (k @ self._alpha).reshape(shape)
        v = self._Linv @ k
        var = max(hp.outputscale - float(v @ v), 0.0)
        out = (mean, np.full(shape, var))
        # the controller asks for the same g twice per cycle (its digest of the
        # last response, then its next command): answer the repeat from here
        self._last_query = (key, out)
        return out[0].copy(), out[1].copy()

    def predictive_cov(self, g: Array, dg: Array, *, full: bool = False) -> Array:
        """Σ^GP_p,t = Cov[J_adh(g) Δg | D_t] (eq. L=1).

        .. math::

            (\\Sigma^{GP}_p)_{ik} = \\delta_{ik} \\sum_j \\sigma^2_{ij}(g)\\, \\Delta g_j^2

        (independent elements, so diagonal). Returns the diagonal (n_p,), or the
        (n_p, n_p) matrix when ``full``.
        """
        dg = _vector("dg", dg, self.n_g, "n_g")
        _, var_J = self.predict(g)
        diag = gp_predictive_cov(var_J, dg)
        return np.diag(diag) if full else diag

    # --------------------------------------------------------------- gpytorch
    def gpytorch_model(self) -> Any:
        """The GPyTorch model (float64) on the current data and hyperparameters.

        An ``ExactGP`` batched over the n_p·n_g elements: train inputs
        (n_p·n_g, N, n_g) (one tensor expanded), targets (n_p·n_g, N), tied
        kernel and noise. Returned in eval mode; needs at least one point.
        """
        if self.n_train == 0:
            raise ValueError("n_train=0: the GPyTorch model needs at least one training point")
        if self._torch_model is not None:
            return self._torch_model
        torch, gpytorch = _import_gpytorch()
        f64 = torch.float64
        B = self.n_p * self.n_g
        x = torch.as_tensor(self._X, dtype=f64).expand(B, self.n_train, self.n_g)
        y = torch.as_tensor(self._Y.T.copy(), dtype=f64)
        lik = gpytorch.likelihoods.GaussianLikelihood(
            noise_constraint=gpytorch.constraints.GreaterThan(1e-12)
        ).to(f64)
        model = _model_class()(x, y, lik).to(f64)
        hp = self.hyperparameters
        model.covar_module.base_kernel.lengthscale = torch.tensor(hp.lengthscale, dtype=f64)
        model.covar_module.outputscale = torch.tensor(hp.outputscale, dtype=f64)
        lik.noise = torch.tensor(hp.noise, dtype=f64)
        model.eval()
        lik.eval()
        self._torch_model = model
        return model

    def _predict_gpytorch(self, g: Array) -> tuple[Array, Array]:
        torch, gpytorch = _import_gpytorch()
        model = self.gpytorch_model()
        model.eval()
        B = self.n_p * self.n_g
        x = torch.as_tensor(g, dtype=torch.float64).reshape(1, 1, self.n_g).expand(B, 1, self.n_g)
        with torch.no_grad(), gpytorch.settings.fast_pred_var(False):
            out = model(x)
            mean = out.mean[:, 0].numpy().reshape(self.n_p, self.n_g)
            var = out.variance[:, 0].numpy().reshape(self.n_p, self.n_g)
        return mean.copy(), var.copy()

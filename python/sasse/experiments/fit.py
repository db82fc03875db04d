"""The storage-scaling law ``S = a0 n^a + b`` (paper Sec. "Storage Scalability").

The paper fits ``S = N^a + b``; with storage in bytes a scale ``a0`` is needed, so the
model here has three parameters.  The fit is a profile least squares: for a fixed
exponent ``a`` the model is linear in ``(a0, b)``, solved exactly; the exponent
minimizing the residual sum of squares is found on a grid and refined by a bounded
scalar search.  No iteration can fail to converge, and a nearly flat curve gives
``a`` near 0 instead of an error.

The scale is constrained, ``a0 >= 0`` (storage that shrinks with n is no power law
to report): a decreasing set of points fits as the constant ``a0 = 0, b = mean``.

Confidence interval of ``a``: the Wald interval ``a ± t_{0.975, m-3} se(a)``, with
``se`` from the Jacobian at the optimum (``s^2 (J^T J)^{-1}``, ``s^2 = RSS / (m - 3)``),
and a residual bootstrap (percentile) as a second opinion.  Both need more than 3
points; with 4 or 5 points they are wide, and the report says so by printing them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PowerLaw", "fit_power_law"]

A_RANGE = (0.0, 2.0)


@dataclass
class PowerLaw:
    a: float                 # exponent
    a0: float                # scale
    b: float                 # offset
    rss: float               # residual sum of squares (in the units of S squared)
    n_points: int
    ci: tuple | None         # Wald 95% interval of a, None with 3 points or a singular J
    ci_bootstrap: tuple | None
    se: float | None

    def __call__(self, n):
        return self.a0 * np.asarray(n, float) ** self.a + self.b

    @property
    def determined(self) -> bool:
        """False when the points do not pin the exponent down: no growth (a0 = 0), the
        best exponent at a bound of the searched range, or a 95% interval covering most
        of that range."""
        if self.a0 <= 0 or not (A_RANGE[0] + 1e-3 < self.a < A_RANGE[1] - 1e-3):
            return False                 # no growth, or the best exponent is a bound of the search
        wide = 0.9 * (A_RANGE[1] - A_RANGE[0])
        return all(ci is None or ci[1] - ci[0] < wide for ci in (self.ci, self.ci_bootstrap))

    def describe(self) -> str:
        if self.a0 <= 0:
            return (f"no growth: the least-squares fit with a0 >= 0 is the constant S = {self.b:.4g} "
                    f"({self.n_points} points), the exponent is not identifiable")
        s = f"S = {self.a0:.4g} n^{self.a:.3f} {'+' if self.b >= 0 else '-'} {abs(self.b):.4g}"
        if self.ci is not None:
            s += f"; exponent 95% CI [{self.ci[0]:.2f}, {self.ci[1]:.2f}] (Wald, {self.n_points} points)"
        if self.ci_bootstrap is not None:
            s += f", [{self.ci_bootstrap[0]:.2f}, {self.ci_bootstrap[1]:.2f}] (residual bootstrap)"
        if self.ci is None and self.ci_bootstrap is None:
            s += f" (no CI: {self.n_points} points for 3 parameters)"
        elif not self.determined:
            s += "; **the exponent is not determined by these points**"
        return s


def _linear(n, S, a):
    """Least-squares (a0 >= 0, b) for a fixed exponent, and its RSS."""
    A = np.c_[n ** a, np.ones_like(n)]
    coef, *_ = np.linalg.lstsq(A, S, rcond=None)
    if coef[0] < 0:
        coef = np.array([0.0, S.mean()])
    r = S - A @ coef
    return coef, float(r @ r)


def _grid_rss(x, Y, grid):
    """RSS of the best (a0, b) for every exponent of ``grid`` and every row of ``Y``
    ``(B, m)``: simple regression of y on u = x^a in closed form, ``(B, G)``."""
    U = x[None, :] ** grid[:, None]                       # (G, m)
    Uc = U - U.mean(1, keepdims=True)
    Yc = Y - Y.mean(1, keepdims=True)
    suu = (Uc * Uc).sum(1)                                # (G,)
    suy = Yc @ Uc.T                                       # (B, G)
    syy = (Yc * Yc).sum(1, keepdims=True)                 # (B, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        # a0 >= 0: a decreasing fit is replaced by the constant (a0 = 0, b = mean).
        rss = syy - np.where((suu > 1e-300) & (suy > 0), suy ** 2 / suu, 0.0)
    return np.maximum(rss, 0.0)


def _profile(x, y, a_range):
    from scipy.optimize import minimize_scalar

    grid = np.linspace(a_range[0], a_range[1], 401)
    rss = _grid_rss(x, y[None, :], grid)[0]
    i = int(np.argmin(rss))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = minimize_scalar(lambda a: _linear(x, y, a)[1], bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-7})
    a = float(res.x) if res.fun <= rss[i] else float(grid[i])
    (a0, b), r = _linear(x, y, a)
    return a, float(a0), float(b), r


def fit_power_law(n, S, *, a_range=A_RANGE, n_bootstrap: int = 1000, seed: int = 0) -> PowerLaw:
    """Fit ``S = a0 n^a + b`` to points ``(n_i, S_i)``, ``a`` in ``a_range``.

    n, S : 1-D arrays of equal length >= 3, n > 0.  Returns a :class:`PowerLaw` with
    the Wald and bootstrap 95% intervals of ``a`` (None with only 3 points).
    """
    n = np.asarray(n, float).ravel()
    S = np.asarray(S, float).ravel()
    if n.size != S.size:
        raise ValueError(f"n and S must have the same length, got {n.size} and {S.size}")
    if n.size < 3:
        raise ValueError(f"fitting S = a0 n^a + b needs at least 3 points, got {n.size}")
    if not (np.isfinite(n).all() and np.isfinite(S).all()) or (n <= 0).any():
        raise ValueError("n must be finite and positive and S finite")
    if np.unique(n).size < 3:
        raise ValueError(f"fitting needs at least 3 distinct n, got {np.unique(n).size}")
    # Work in units of the data's scale so the grid search and the Jacobian are well conditioned.
    ns, Ss = n.max(), max(np.abs(S).max(), 1e-300)
    x, y = n / ns, S / Ss
    a, a0, b, rss = _profile(x, y, a_range)
    m = n.size
    ci = ci_boot = se = None
    if m > 3:
        from scipy.stats import t as student_t

        dof = m - 3
        J = np.c_[x ** a, a0 * x ** a * np.log(x), np.ones_like(x)]   # d/d(a0, a, b)
        s2 = rss / dof
        try:
            cov = s2 * np.linalg.inv(J.T @ J)
            if np.isfinite(cov[1, 1]) and cov[1, 1] >= 0:
                se = float(np.sqrt(cov[1, 1]))
                q = float(student_t.ppf(0.975, dof))
                ci = (a - q * se, a + q * se)
        except np.linalg.LinAlgError:
            pass
        if n_bootstrap > 0:
            rng = np.random.default_rng(seed)
            fitted = a0 * x ** a + b
            res = (y - fitted) * np.sqrt(m / dof)       # inflate for the fitted degrees of freedom
            Yb = fitted[None, :] + rng.choice(res, (n_bootstrap, m))
            grid = np.linspace(a_range[0], a_range[1], 2001)
            boots = grid[np.argmin(_grid_rss(x, Yb, grid), axis=1)]
            ci_boot = (float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5)))
    # Back to the data's units: S = Ss (a0 (n/ns)^a + b).
    return PowerLaw(a=a, a0=a0 * Ss / ns ** a, b=b * Ss, rss=rss * Ss ** 2, n_points=m, ci=ci,
                    ci_bootstrap=ci_boot, se=se)

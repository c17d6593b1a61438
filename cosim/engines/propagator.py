"""Exact propagation of one affine configuration: the fast path of the switched engine.

Within one configuration (gates, diodes, shaft direction and mechanism inputs fixed) an
affine system obeys ``dX/dt = A X + b``. With ``Y = [X_r, 1]`` over the states that
something depends on, ``dY/dt = M Y`` and, if ``M = V diag(λ) V⁻¹``,

    Y(s) = V (e^{λ s} ∘ w),   w = V⁻¹ Y(0).

Everything the engine needs follows in closed form from the modal coordinates ``w``:

- the state at any instant (event location is root finding on a sum of exponentials);
- ``∫ Y ds`` and ``∫∫ Y ds ds`` with φ₁(λ, h) = (e^{λh} − 1)/λ and
  φ₂(λ, h) = (e^{λh} − 1 − λh)/λ² (cycle averages; integrator states such as a shaft angle,
  which nothing depends on and which make ``M`` defective, are recovered by quadrature);
- every power that is a quadratic form ``Yᵀ Q Y`` (branch ``v·i``, mechanical work and
  friction, shaft power of each motor) integrated exactly:
  ``∫ Yᵀ Q Y ds = Σ_ij (VᵀQV)_ij w_i w_j φ₁(λ_i + λ_j, h)``.

So the ledger closes to rounding error, with no step-size control at all. The
decomposition is computed once per configuration and cached. It is refused (and the
engine falls back to ``solve_ivp``) when ``V`` is ill-conditioned, i.e. ``M`` is close to
defective, or when a quadratic form or guard touches an integrator state.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

__all__ = ["ModalSegment", "modal_segment", "modal_segments", "phi1", "phi2"]

#: Where guards are sampled, as fractions of a segment: geometric near 0 for the fast
#: modes, uniform over the segment.
SAMPLE_FRACTIONS = np.unique(np.concatenate([np.logspace(-10, 0, 31), np.linspace(0, 1, 25)[1:]]))
#: Largest condition number of the eigenvector matrix accepted for modal propagation.
MAX_CONDITION = 1e9


def phi1(lam: np.ndarray, h: float) -> np.ndarray:
    """(e^{λh} − 1)/λ, equal to h at λ = 0 [s]."""
    x = lam * h
    small = np.abs(x) < 1e-6
    safe = np.where(small, 1.0, lam)
    return np.where(small, h * (1.0 + x / 2.0 + x * x / 6.0), np.expm1(x) / safe)


def phi2(lam: np.ndarray, h: float) -> np.ndarray:
    """(e^{λh} − 1 − λh)/λ², equal to h²/2 at λ = 0 [s²]."""
    x = lam * h
    small = np.abs(x) < 1e-3
    safe = np.where(small, 1.0, lam)
    series = h * h * (0.5 + x / 6.0 + x * x / 24.0 + x**3 / 120.0)
    return np.where(small, series, (np.expm1(x) - x) / (safe * safe))


#: Below this |λh| the increment integrals take their series (the closed forms cancel).
SERIES_LIMIT = 0.1
_ORDER = 10
_K = np.arange(1, _ORDER + 1)
_FACT = np.cumprod(_K).astype(float)
#: ψ(x, y)/h = Σ_{k,l≥1} x^k y^l / (k! l! (k + l + 1)), the coefficients of the series.
PSI_SERIES = 1.0 / (np.outer(_FACT, _FACT) * (_K[:, None] + _K[None, :] + 1))


def _phi1_minus_h(lam: np.ndarray, h: float) -> np.ndarray:
    """φ₁(λ, h) − h = (e^{λh} − 1 − λh)/λ, its series for small λh, 0 at λ = 0 [s]."""
    x = lam * h
    small = np.abs(x) < 1e-3
    safe = np.where(small, 1.0, lam)
    series = h * x * (0.5 + x / 6.0 + x * x / 24.0 + x**3 / 120.0)
    return np.where(small, series, (np.expm1(x) - x) / safe)


def _psi(lam: np.ndarray, h: float, q: np.ndarray) -> np.ndarray:
    """``ψ_ij = ∫₀ʰ (e^{λ_i s} − 1)(e^{λ_j s} − 1) ds`` for every pair [s].

    Closed form ``φ₁(λ_i + λ_j) − φ₁(λ_i) − (φ₁(λ_j) − h)``; where both ``|λh|`` are
    below `SERIES_LIMIT` it cancels, and the double series is used.
    """
    pair = np.add.outer(lam, lam)
    psi = phi1(pair, h) - (q + h)[:, None] - q[None, :]
    x = lam * h
    small = np.abs(x) < SERIES_LIMIT
    if small.any():
        xs = x[small]
        P = np.power.outer(xs, _K)  # (n_small, order)
        ser = h * (P @ PSI_SERIES @ P.T)
        idx = np.flatnonzero(small)
        psi[np.ix_(idx, idx)] = ser
    return psi


@dataclass
class ModalSegment:
    """Modal form of one configuration; see the module docstring.

    Attributes
    ----------
    r, integ : ndarray of int
        Indices (in X) of the modal states and of the integrator states.
    lam, V, Vinv : ndarray
        Eigenvalues [1/s] and eigenvectors of ``M`` (size ``len(r) + 1``).
    m_integ : ndarray
        Rows of ``M`` giving the integrator states' derivatives from ``Y``.
    guards_V : ndarray
        Guard rows times ``V``: guard ``j`` at ``s`` is ``Re(guards_V[j] @ (e^{λs} ∘ w))``,
        evaluated in increment form ``g_j(0) + Re(guards_V[j] @ ((e^{λs} − 1) ∘ w))``.
    guards_Y : ndarray
        Guard rows on ``Y`` (their value ``g_j(0)`` at a segment's start, free of the
        rounding error that large cancelling modal coordinates carry).
    energy_T : ndarray
        ``(n_energy, m*m)``: the flattened ``VᵀQV`` of each power.
    energy_Q : ndarray
        ``(n_energy, m, m)``: each power's ``Q + Qᵀ`` on ``Y`` (the cross term of the
        increment form, see `advance`).
    z_rows : ndarray
        ``[G_r, h]``: tableau solution rows on ``Y`` (node voltages then branch currents).
    """

    r: np.ndarray
    integ: np.ndarray
    lam: np.ndarray
    V: np.ndarray
    Vinv: np.ndarray
    m_integ: np.ndarray
    guards_V: np.ndarray
    energy_T: np.ndarray
    z_rows: np.ndarray
    sample_fractions: np.ndarray
    inv_lam: np.ndarray
    lam_zero: np.ndarray | None
    held: np.ndarray
    g_held: np.ndarray | None
    inv_pair: np.ndarray
    pair_zero: np.ndarray | None
    guards_Y: np.ndarray
    energy_Q: np.ndarray | None = None
    split: bool = False

    # Only the NumPy path reads these (the compiled kernel forms its own): built on demand.
    @functools.cached_property
    def guards_dV(self) -> np.ndarray:
        """``guards_V * λ`` (time derivative of the guards)."""
        return self.guards_V * self.lam

    @functools.cached_property
    def lam_pair(self) -> np.ndarray:
        """``λ_i + λ_j`` for every pair [1/s]."""
        return np.add.outer(self.lam, self.lam)

    # -- evaluation --------------------------------------------------------------------
    def modal(self, X: np.ndarray) -> np.ndarray:
        """Modal coordinates ``w`` of the state ``X`` (call before the guards are used)."""
        y = np.empty(len(self.r) + 1)
        y[:-1] = X[self.r]
        y[-1] = 1.0
        self.cur_g0 = self.guards_Y @ y
        if self.g_held is None:
            self.cur_gV, self.cur_gdV = self.guards_V, self.guards_dV
        else:
            held = self.g_held @ X[self.held]
            self.cur_gV = self.guards_V + np.multiply.outer(held, self.V[-1])
            self.cur_gdV = self.cur_gV * self.lam
            self.cur_g0 = self.cur_g0 + held
        return self.Vinv @ y

    def guards(self, w: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Guard values at the offsets ``s`` [s], shape ``(len(s), n_guards)``."""
        E = np.expm1(np.multiply.outer(s, self.lam)) * w
        return (E @ self.cur_gV.T).real + self.cur_g0

    def advance(self, X: np.ndarray, w: np.ndarray, h: float):
        """State, ``∫X``, energy integrals and ``∫Y`` over ``[0, h]`` [s].

        Everything in increment form, ``Y(s) = Y0 + D(s)`` with ``D = V((e^{λs} − 1) ∘ w)``:
        ``∫Y = Y0 h + V((φ₁ − h) ∘ w)`` and ``∫YᵀQY = h Y0ᵀQY0 + Y0ᵀ(Q + Qᵀ)∫D + ∫DᵀQD``.
        Exact in exact arithmetic like the plain modal sums, but a far equilibrium (a
        slow mode: ``w`` huge, ``λ`` tiny) no longer cancels to the rounding of ``w``.
        """
        lam = self.lam
        x = lam * h
        em1 = np.expm1(x)
        q = _phi1_minus_h(lam, h)  # φ₁ − h, accurate where λh is small
        y0 = np.append(X[self.r], 1.0)
        Xn = np.empty_like(X)
        iD = (self.V @ (q * w)).real
        iY = y0 * h + iD
        # Increment form (exactly X at h = 0), as the guards.
        Xn[self.r] = X[self.r] + (self.V @ (em1 * w)).real[:-1]
        iX = np.empty_like(X)
        iX[self.r] = iY[:-1]
        if len(self.integ):
            p2 = (em1 - x) * self.inv_lam**2
            small = np.abs(x) < 1e-3  # cancellation: use the series there
            if small.any():
                xs = x[small]
                p2[small] = h * h * (0.5 + xs / 6.0 + xs * xs / 24.0 + xs**3 / 120.0)
            iiY = (self.V @ (p2 * w)).real
            xi = X[self.integ]
            Xn[self.integ] = xi + self.m_integ @ iY
            iX[self.integ] = xi * h + self.m_integ @ iiY
        psi = _psi(lam, h, q)
        W = np.multiply.outer(w, w) * psi
        energies = (self.energy_T @ W.ravel()).real
        Q2 = self.energy_Q
        energies += h * np.einsum("i,kij,j->k", y0, Q2, y0) / 2 + (Q2 @ iD) @ y0
        return Xn, iX, energies, iY

    def advance_many(self, X: np.ndarray, w: np.ndarray, hs: np.ndarray):
        """`advance`'s state and energy integrals at many offsets ``hs`` [s] at once.

        Returns ``(Xn, energies)`` with one row per offset, each computed from ``X`` at
        offset 0 (dense output: no accumulated error between samples).
        """
        hs = np.asarray(hs, dtype=float)
        lam = self.lam
        x = np.multiply.outer(hs, lam)
        em1 = np.expm1(x)
        Xn = np.repeat(X[None, :], len(hs), axis=0)
        Xn[:, self.r] += ((em1 * w) @ self.V.T).real[:, :-1]
        if len(self.integ):
            p1 = em1 * self.inv_lam
            if self.lam_zero is not None:
                p1[:, self.lam_zero] = hs[:, None]
            iY = ((p1 * w) @ self.V.T).real
            Xn[:, self.integ] += iY @ self.m_integ.T
        pp = np.expm1(np.multiply.outer(hs, self.lam_pair)) * self.inv_pair
        if self.pair_zero is not None:
            pp[:, self.pair_zero] = hs[:, None]
        W = (np.multiply.outer(w, w)[None] * pp).reshape(len(hs), -1)
        return Xn, (W @ self.energy_T.T).real

    def first_crossing(self, w: np.ndarray, h: float):
        """Earliest ``(s, j)`` in ``(0, h]`` where guard ``j`` goes negative, or ``None``.

        The guards are sampled on points that resolve both the fastest modes (near
        ``s = 0``) and the whole segment, then the first bracket is refined by safeguarded
        Newton steps.
        """
        s = self.sample_fractions * h
        g = self.guards(w, s)
        neg = g < 0.0
        rows = np.flatnonzero(neg.any(axis=1))
        if not len(rows):
            return None
        k = rows[0]
        lo = s[k - 1] if k > 0 else 0.0
        hi = s[k]
        best = None
        for j in np.flatnonzero(neg[k]):
            root = self._refine(w, j, lo, hi)
            if best is None or root < best[0]:
                best = (root, int(j))
        return best

    def _refine(self, w: np.ndarray, j: int, lo: float, hi: float) -> float:
        """Root of guard ``j`` in ``[lo, hi]`` (positive at lo, negative at hi)."""
        cv, cdv, lam = self.cur_gV[j] * w, self.cur_gdV[j] * w, self.lam
        g0 = self.cur_g0[j]
        tol = 1e-12 * hi + 1e-18  # far below any time constant of interest
        # Start from the secant of the bracket, then safeguarded Newton steps.
        g_lo = float(g0 + (cv @ np.expm1(lam * lo)).real)
        g_hi = float(g0 + (cv @ np.expm1(lam * hi)).real)
        if g_lo < 0.0:
            # Negative at the segment start (never sampled): due at once, e.g. a shaft
            # breaking away the instant it stops. The secant of two negative values would
            # point to a negative time, and a negative step blows up the fast modes.
            return lo
        x = hi - g_hi * (hi - lo) / (g_hi - g_lo) if g_hi != g_lo else 0.5 * (lo + hi)
        if not lo <= x <= hi:
            x = 0.5 * (lo + hi)
        for _ in range(60):
            e = np.exp(lam * x)
            g = float(g0 + (cv @ np.expm1(lam * x)).real)
            if g < 0.0:
                hi = x
            else:
                lo = x
            dg = float((cdv @ e).real)
            step = x - g / dg if dg != 0.0 else 0.5 * (lo + hi)
            if abs(step - x) <= tol or hi - lo <= tol:
                return x
            x = step if lo < step < hi else 0.5 * (lo + hi)
        return hi


#: Relative shifts tried in turn to split the repeated eigenvalues of a defective matrix.
SPLIT_STEPS = (1e-9, 1e-8, 1e-7)


def split_modes(M: np.ndarray, rel: float) -> np.ndarray:
    """``M`` (or a stack of them) with its diagonal shifted apart by ``rel`` (relative).

    Each diagonal entry but the last (the constant row) moves by ``rel`` times its size
    (1 where it is 0), distinct per row, so that repeated eigenvalues separate and ``V``
    becomes usable; the model changes by that much, far below every tolerance.
    """
    m = M.shape[-1]
    out = M.copy()
    # The diagonal but its last entry, as a view of the flattened matrices.
    diag = out.reshape(*M.shape[:-2], m * m)[..., : (m - 1) * (m + 1) : m + 1]
    d = np.abs(diag)
    d[d == 0] = 1.0
    diag -= rel * d * _split_weights(m)
    return out


@functools.lru_cache(maxsize=64)
def _split_weights(m: int) -> np.ndarray:
    """Distinct factors 1 … 2 of each row's split (`split_modes`)."""
    return 1.0 + np.arange(m - 1) / max(m - 1, 1)


def _modes(M: np.ndarray):
    """``(λ, V, V⁻¹)`` of ``M``, or ``None`` if ``V`` is too ill-conditioned to use.

    The condition test takes ``‖V‖_F ‖V⁻¹‖_F``, an upper bound of the 2-norm condition
    number (at most ``m`` times it) that needs no SVD: it errs towards splitting.
    """
    lam, V = np.linalg.eig(M)
    if not np.isfinite(lam).all():
        return None
    try:
        Vinv = np.linalg.inv(V)
    except np.linalg.LinAlgError:
        return None
    cond2 = np.vdot(V, V).real * np.vdot(Vinv, Vinv).real  # (‖V‖_F ‖V⁻¹‖_F)²
    if not cond2 <= MAX_CONDITION**2:  # also refuses NaN
        return None
    return lam, V, Vinv


def _sort_states(A, b, guards, quadratics, z_rows):
    """``(r, integ, cols, held, g_held)``: modal, integrator and held states of ``dX/dt =
    A X + b`` (see `modal_segment`), or ``None`` if an integrator state that moves enters
    a guard, a power or a tableau row."""
    n = A.shape[0]
    integ = np.flatnonzero(~A.any(axis=0))
    if not len(integ):
        # Every state feeds some derivative (the common case): nothing to sort out.
        return np.arange(n), integ, np.arange(n + 1), integ, None
    # Held states (integrators with zero derivative, e.g. the angle of a stuck shaft)
    # may enter the guards: their constant value is folded in when a segment starts.
    # If a power or a tableau row needs one, it stays a modal state (zero row:
    # eigenvalue 0).
    held_mask = ~A[integ].any(axis=1) & (b[integ] == 0.0)
    aq = np.abs(quadratics)
    touched = (aq.max(axis=(0, 2)) > 0) | (aq.max(axis=(0, 1)) > 0)
    touched |= np.abs(z_rows).max(axis=0) > 0
    free = integ[~held_mask]
    if len(free) and (np.abs(guards[:, free]).max() > 0 or touched[free].any()):
        return None
    held = integ[held_mask]
    keep = held[touched[held]]
    if len(keep):
        integ = integ[~np.isin(integ, keep)]
        held = held[~touched[held]]
    is_r = np.ones(n, dtype=bool)
    is_r[integ] = False
    r = np.flatnonzero(is_r)
    g_held = guards[:, held] if len(held) and np.abs(guards[:, held]).max() > 0 else None
    return r, integ, np.append(r, n), held, g_held


def modal_segment(
    A: np.ndarray,
    b: np.ndarray,
    guards: np.ndarray,
    quadratics: np.ndarray,
    z_rows: np.ndarray,
    split: bool = False,
) -> ModalSegment | None:
    """Build the modal form, or ``None`` when it would be inaccurate.

    Parameters
    ----------
    A, b : ndarray
        ``dX/dt = A X + b``.
    guards : ndarray
        ``(n_guards, n + 1)``: guard ``j`` is ``guards[j] @ [X, 1]``; the engine keeps
        each guard ≥ 0 inside a configuration.
    quadratics : ndarray
        ``(n_power, n + 1, n + 1)``: power ``k`` is ``[X, 1]ᵀ Q_k [X, 1]`` [W].
    z_rows : ndarray
        ``(n_z, n + 1)``: the tableau solution ``z = z_rows @ [X, 1]``.
    split : bool
        Split repeated eigenvalues at once (the caller knows the matrix is defective).
    """
    n = A.shape[0]
    sorted_states = _sort_states(A, b, guards, quadratics, z_rows)
    if sorted_states is None:
        return None
    r, integ, cols, held, g_held = sorted_states
    m = len(r) + 1
    full = m == n + 1  # no integrator states: use the rows as they are
    M = np.zeros((m, m))
    M[:-1, :-1] = A if full else A[np.ix_(r, r)]
    M[:-1, -1] = b if full else b[r]
    was_split = split
    modes = None if split else _modes(M)
    if modes is None:
        was_split = True
        # Defective (e.g. a critically damped servo: a double pole with one eigenvector).
        # Split the repeated eigenvalues: shift each diagonal entry by a relative 1e-9
        # (distinct per row; up to 1e-7 if that is not enough); the model changes by
        # that much, far below every tolerance, and V becomes usable.
        for rel in SPLIT_STEPS:  # the smallest split that works
            modes = _modes(split_modes(M, rel))
            if modes is not None:
                break
        else:
            return None
    lam, V, Vinv = modes
    m_integ = np.zeros((len(integ), m))
    if len(integ):
        m_integ[:, :-1] = A[np.ix_(integ, r)]
        m_integ[:, -1] = b[integ]
    gV = (guards if full else guards[:, cols]) @ V
    Q = quadratics if full else quadratics[:, cols][:, :, cols]
    # VᵀQ_kV for every k, as two flat products (a stacked matmul is several times slower).
    nq = len(Q)
    QV = (Q.reshape(nq * m, m) @ V).reshape(nq, m, m)
    T = np.swapaxes((np.swapaxes(QV, 1, 2).reshape(nq * m, m) @ V).reshape(nq, m, m), 1, 2)
    T = T.reshape(nq, m * m)
    rows = {"guards_Y": guards if full else guards[:, cols], "energy_Q": Q + np.swapaxes(Q, 1, 2)}
    rows["z_rows"] = z_rows if full else z_rows[:, cols]
    return _segment(lam, V, Vinv, was_split, r, integ, m_integ, gV, T, held, g_held, **rows)


def _segment(lam, V, Vinv, split, r, integ, m_integ, gV, T, held, g_held, **rows) -> ModalSegment:
    """The `ModalSegment` of the modes ``lam, V, Vinv`` and the rows on them (``rows``:
    ``guards_Y``, ``energy_Q``, ``z_rows``), with the tables the advance reads: 1/λ and
    1/(λᵢ + λⱼ), 0 where the denominator is 0 (flagged), as the native core's
    ``pa_modal_tables`` makes them."""
    pair = np.add.outer(lam, lam)
    lam_z, pair_z = lam == 0, pair == 0
    inv_lam = np.divide(1.0, lam, out=np.zeros_like(lam), where=~lam_z)
    inv_pair = np.divide(1.0, pair, out=np.zeros_like(pair), where=~pair_z)
    modes = {"lam": lam, "V": V, "Vinv": Vinv, "split": split, "inv_lam": inv_lam}
    modes["lam_zero"] = np.flatnonzero(lam_z) if lam_z.any() else None
    modes["inv_pair"], modes["pair_zero"] = inv_pair, pair_z if pair_z.any() else None
    states = {"r": r, "integ": integ, "m_integ": m_integ, "held": held, "g_held": g_held}
    on_modes = {"guards_V": gV, "energy_T": T, "sample_fractions": SAMPLE_FRACTIONS}
    return ModalSegment(**modes, **states, **on_modes, **rows)


def modal_segments(*stacked: np.ndarray, split: bool = False) -> list[ModalSegment | None]:
    """`modal_segment` of several systems of one shape at once: ``stacked`` is its
    ``A, b, guards, quadratics, z_rows``, each stacked along axis 0.

    The same forms as one call each (stacked LAPACK calls), for far less overhead: the
    switched engine rebuilds every configuration's form whenever it relinearises
    nonlinear mechanics. A system with integrator states, or one whose eigenvectors are
    too ill-conditioned at the first attempt, takes `modal_segment` alone.
    """
    A, b, guards, quadratics, z_rows = stacked
    k, n = A.shape[0], A.shape[1]
    m = n + 1
    simple = A.any(axis=1).all(axis=1)  # no integrator states (every column used)
    out: list[ModalSegment | None] = [None] * k
    M = np.zeros((k, m, m))
    M[:, :-1, :-1] = A
    M[:, :-1, -1] = b
    if split:  # the shift of `modal_segment`'s first split attempt
        M = split_modes(M, SPLIT_STEPS[0])
    lam, V = np.linalg.eig(M)
    ok = simple & np.isfinite(lam).all(axis=1)
    try:
        Vinv = np.linalg.inv(np.where(ok[:, None, None], V, np.eye(m)))
    except np.linalg.LinAlgError:  # an exactly singular V must not fail the others
        Vinv = np.zeros_like(V)
        for j in np.flatnonzero(ok):
            try:
                Vinv[j] = np.linalg.inv(V[j])
            except np.linalg.LinAlgError:
                ok[j] = False
    cond2 = (
        np.einsum("kij,kij->k", V.conj(), V).real * np.einsum("kij,kij->k", Vinv.conj(), Vinv).real
    )
    ok &= cond2 <= MAX_CONDITION**2
    gV = guards @ V
    nq = quadratics.shape[1]
    # VᵀQV as two products per system over all its powers at once (as `modal_segment`)
    QV = (quadratics.reshape(k, nq * m, m) @ V).reshape(k, nq, m, m)
    T = (np.swapaxes(QV, 2, 3).reshape(k, nq * m, m) @ V).reshape(k, nq, m, m)
    T = np.swapaxes(T, 2, 3).reshape(k, nq, m * m)
    Q2 = quadratics + np.swapaxes(quadratics, 2, 3)
    r, integ, m_integ = np.arange(n), np.zeros(0, dtype=int), np.zeros((0, m))
    for j in range(k):
        if not ok[j]:
            out[j] = modal_segment(A[j], b[j], guards[j], quadratics[j], z_rows[j], split=split)
            continue
        rows = {"guards_Y": guards[j], "energy_Q": Q2[j], "z_rows": z_rows[j]}
        out[j] = _segment(
            lam[j], V[j], Vinv[j], split, r, integ, m_integ, gV[j], T[j], integ, None, **rows
        )
    return out

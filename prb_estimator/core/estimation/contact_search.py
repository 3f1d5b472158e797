"""
Contacts anywhere: how many contacts, where and how hard, from one tracked shape.

Given one frame (the tracked shape, its sigma, optionally its registration priors, and the field
and gradient at the tip magnet of a known magnet model), find the number of contacts 0..K, each
contact's arc length s_k (a continuous unknown), its lateral force and the contact point.

The chain. The PRB chain is cut into `n_segments` equal segments (Fig. 2a) of the flexible tube,
independently of the contacts; a contact at arc length s on link l (joint point r_l, tangent
x_l, arc length σ_l of r_l) acts at the chain point P(s) = r_l + (s − σ_l) x_l (the chain's link
there; the chain is not cut at s).

The force. F_k = N(s_k) λ_k: two components λ_k (N) in the tube's normal plane at s_k, with
N(s) = (n_1, n_2) the orthonormal pair normal to the tracked curve's tangent t(s):
n_1 = (e_y − t_y t) / |e_y − t_y t|, n_2 = t × n_1 (e_y, e_z at rest). t(s) comes from a smooth
(Chebyshev, least squares) fit of the tracked points, so N is a known, smooth function of s and
does not depend on Θ.

Equilibrium (Eqs. 14–15, 25–28). g(Θ, λ, s) = K Θ − τ_mag − τ_weight − Σ_k τ_k = 0, with
τ_k,i = a_i · ((P(s_k) − r_i) × F_k) for the dofs i proximal to s_k. A force on a rigid link is
exactly the pair (1 − w) F at r_l and w F at r_(l+1), w = (s − σ_l)/ℓ_l (same torque about every
proximal joint; the joint at r_(l+1) does not feel it), so it is given to
:class:`~prb_estimator.core.model.equilibrium.Equilibrium` as `Loads.point_forces` and the solver
and ∂g/∂Θ are those of the package. The new columns
(:meth:`ContactSearchEstimator.contact_columns`):

    ∂g_i/∂λ_k = −(a_i × (P_k − r_i))ᵀ N_k
    ∂g_i/∂s_k = −[(a_i × x_l) · F_k + (a_i × (P_k − r_i)) · N'_k λ_k]     (∂P/∂s = x_l)

both zero for the dofs distal to s_k; τ is continuous in s across a joint (the lever of the joint
at r_l vanishes there), its s-derivative jumps with the tangent.

The fit. Unknowns p = (λ_1..λ_K, s_1..s_K, registration), Θ on the equilibrium manifold
(implicit function theorem: dΘ/dp = −(∂g/∂Θ)⁻¹ ∂g/∂p, as in tracked_shape.py). Whitened
residuals e: every tracked point against the chain's point at its arc length (that of the smooth
fit, or given), w (r(s_p; Θ) − m_p'), m_p' = m_p + t + ω × m_p (the registration of fused.py);
a weak prior λ/σ_F (`force_prior_sigma`); the registration priors; a common shift δ of the
tracked points' arc lengths (r(s_p + δ; Θ), ∂r/∂δ = x_l; prior `arc_shift_sigma`: where the
tracked curve starts relative to the clamp is known only to the tracker's noise).
Levenberg–Marquardt on χ² = |e|² with the reduced Jacobian, s kept in [margin, L_flex − margin]
and ordered s_1 < s_2 < … at least `min_separation` apart (projection after each step); an arc
length at an end of that range which the step would carry past it is held there for the step
(an active bound), so the step and its convergence test are those of what can still move.

Known contacts. A contact may be given (:class:`ContactPrior`): its arc length fixed (sigma 0:
held by a prior of `HELD_ARC_SIGMA`) or with a prior (mean μ, sigma σ: a residual (s − μ)/σ);
its force is estimated with the others. Given contacts are in every fit and never counted or
dropped; the count below is of the contacts found beside them.

The count. Greedy: from the best fit with k − 1 contacts, a scan over a grid of arc lengths
(a linearised fit of one more force at each, the present unknowns profiled out) gives starts;
the best joint refinement with k contacts is kept. Contact k is accepted when its likelihood
ratio Δχ² = χ²_(k−1) − χ²_k exceeds c = χ²₃⁻¹(1 − α) (three new unknowns: two force components
and the arc length; α = `false_alarm` per added contact), every contact's drop-one Δχ² does,
and its force passes the test in its direction (its Wald statistic at its arc length,
λᵀ Σ_λ|s⁻¹ λ, exceeds c); else the search stops at k − 1. α = 1e-4 (c = 21.1) by default: the
scan looks over the whole tube for the best arc length, so a frame's false-alarm rate is several
times α (on held-out contact-free rod frames at 0.1 mm noise, α = 1e-3 gave Δχ² above c in
about 10 % of them). A fit with a found contact held at the distal bound s = L_flex − margin
is not a candidate (`distal_guard`): the PRB's form error near the magnet, or an error of the
magnet's model, looks like a load at the tip, which the bound's contact stands in for; the best
of the other starts is taken instead (a contact within a grid step of the bound is still found
when its arc length settles inside it). When every start with k contacts ends held at the bound
(two contacts that one contact at the tip explains best) and the best of them gains more than
c, count k is not accepted but count k + 1 is tried from that fit: its scan seeds the starts and
its χ² is the reference of the likelihood ratio (below the χ² of the unheld fits tried, so the
test is conservative). The starts are the local maxima of the scan's gain over the arc lengths
at least `min_separation` from the present contacts (the edge of that exclusion counts: the gain
beside a contact often falls away from it with no interior maximum). BIC χ² + n_p ln(n_e) is
reported per count. A warm start (`starts`: the contacts a frame before had,
e.g. a tracker's prediction) begins the count at them: their joint refinement, then the weakest
whose drop-one Δχ² is at most c is dropped (refit) until every one passes, then the greedy
search goes on for more. A warm fit whose shape χ² fails the goodness-of-fit test (above the
χ²_(n_e − n_p) quantile 1 − `false_alarm`: the starts led it astray) is not used: the search
starts from no contact found. The chosen fit is put to the same test
(`ContactSearchResult.fits`): a shape that fails it is not explained by the model with the
contacts found (a contact the search could not place, the model's calibration, the shape's
sigma, or a shape and field of different moments), and what was found is uncertain beyond its
stated covariance. Known contacts with an arc-length prior are held at their prior means during
the count and released to their priors in a last refinement of the chosen fit (a
contact free to wander would otherwise take the place of one the count is still to find).

The detection limit. At arc length s, with the chosen fit's unknowns profiled out, the Fisher
information of a new contact's force is I(s) = A⊥ᵀ A⊥ (A = ∂e/∂λ at s, ⊥: orthogonal to the
columns of the present unknowns). A force F gives a χ² gain at its arc length distributed as
the noncentral χ²₂(δ), δ = Fᵀ I F; the limit is a stated power: the force, in its least visible
direction, whose gain exceeds c with probability β = `power` (0.95),

    F_lim(s) = (δ_β / λ_min(I(s)))^½,   P(χ²₂(δ_β) > c) = β      (δ_β = 37.8 at c = 21.1),

so a contact above it is missed in at most 1 − β of frames for want of evidence (the profile over
s only adds to its gain); below it a miss is expected. A found contact's own limit is
(δ_β λ_max(Σ_λk|s))^½, Σ_λk|s the covariance of its force at its arc length held, the other
unknowns profiled (the same quantity at the fit). The limit is of detection, not of location:
a force and its arc length trade against each other (a larger force nearer the clamp bends the
proximal links alike), so a contact well above the limit may be found several mm off, and beside a
contact found the limit near it rises steeply (the two are not separable there).

The covariance of p is the Gauss–Newton inverse on the equilibrium manifold (the reduced
Jacobian spans its tangent space: the same Σ = Z (Zᵀ EᵀE Z)⁻¹ Zᵀ as fused.py, restricted to p):
Σ_p = (JᵀJ)⁻¹ including the priors; the force's 3×3 covariance is D Σ Dᵀ with D = ∂F/∂(λ_k, s_k)
= (N_k, N'_k λ_k), the point's likewise with ∂P/∂p = ∂P/∂Θ dΘ/dp + x_l ∂s_k/∂p.
To Σ_p is added the share of one more contact the count may not have resolved
(:meth:`ContactSearchEstimator.unresolved_covariance`): its load, taken up by the contacts
found, moves them by more than the noise does (a contact found alone where two act lies between
them, several of its own sigmas from either). Its force has the prior sigma
`unresolved_force_sigma` and its arc length is unknown; the mixture over where it is, or that
there is none, weighed by the shape, is what the contacts found are stated with. A fit with
`max_contacts` found has no room for it.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import chebyshev as cheb
from scipy.optimize import brentq
from scipy.stats import chi2 as chi2_dist
from scipy.stats import ncx2

from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.fused import FusedEstimator, Measurements
from prb_estimator.core.model.loads import Loads
from prb_estimator.core.model.sensitivity import EquilibriumSensitivity
from prb_estimator.core.model.solvers import SolverOptions, solve
from prb_estimator.core.screw import cross, skew

E_Y = np.array([0.0, 1.0, 0.0])
HELD_ARC_SIGMA = 1e-7      # m: the prior that holds a known contact's fixed arc length
DISTAL_TOL = 1e-4          # m: a found contact this close to the distal bound is held by it


@dataclass(frozen=True)
class ContactPrior:
    """A contact that is known to be there: its arc length (m), fixed (sigma 0) or a prior."""

    arc_length: float
    sigma: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.arc_length) and math.isfinite(self.sigma)
                and self.sigma >= 0):
            raise ValueError(f'a known contact needs a finite arc length and sigma ≥ 0, got '
                             f'{self.arc_length}, {self.sigma}')

    @property
    def weight(self) -> float:
        """Return 1/σ of its arc-length residual (1/m)."""
        return 1.0 / (self.sigma if self.sigma > 0 else HELD_ARC_SIGMA)


# -- the tracked curve ------------------------------------------------------------------------
@dataclass
class TrackedCurve:
    """
    A smooth least-squares fit of a tracked shape: its arc length and normal planes.

    p(u) = Σ c_j T_j(u), u ∈ [−1, 1] the points' normalised chord parameter; s(u) its arc
    length (dense trapezoid); `point_arcs` the tracked points' arc lengths.
    """

    coef: np.ndarray            # (degree + 1, 3) Chebyshev coefficients
    u: np.ndarray               # (n_dense,) parameter
    s: np.ndarray               # (n_dense,) arc length at u, m
    point_arcs: np.ndarray      # (n,) m

    @classmethod
    def fit(cls, points, degree: int = 8, arc_lengths=None, n_dense: int = 2001):
        """Fit the curve through tracked points (n, 3) base to tip; `arc_lengths` if known."""
        P = np.asarray(points, dtype=float)
        chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
        u = 2.0 * chord / chord[-1] - 1.0
        coef = cheb.chebfit(u, P, min(int(degree), len(P) - 2))
        ud = np.linspace(-1.0, 1.0, n_dense)
        speed = np.linalg.norm(cheb.chebval(ud, cheb.chebder(coef)).T, axis=1)
        sd = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(ud))])
        arcs = np.interp(u, ud, sd) if arc_lengths is None else np.asarray(arc_lengths, float)
        return cls(coef, ud, sd, arcs)

    @property
    def derivatives(self):
        """Return the Chebyshev coefficients of p' and p'' (kept: a frame's curve is fixed)."""
        kept = self.__dict__.get('_derivatives')
        if kept is None:
            d1c = cheb.chebder(self.coef)
            kept = self.__dict__['_derivatives'] = (d1c, cheb.chebder(d1c))
        return kept

    def frame(self, s):
        """
        Return t (K, 3), N (K, 3, 2) and dN/ds (K, 3, 2) at arc lengths s (K,).

        t = p'/|p'|, t' = (p'' − t (t · p''))/|p'|² (du/ds = 1/|p'|); n_1 = v/|v|, v = e_y − t_y t;
        n_2 = t × n_1, differentiated likewise.
        """
        s = np.atleast_1d(np.asarray(s, dtype=float))
        u = np.interp(s, self.s, self.u)
        d1c, d2c = self.derivatives
        d1 = cheb.chebval(u, d1c).T.reshape(-1, 3)
        d2 = cheb.chebval(u, d2c).T.reshape(-1, 3)
        sp = np.linalg.norm(d1, axis=1)[:, None]
        t = d1 / sp
        dt = (d2 - t * np.sum(t * d2, axis=1, keepdims=True)) / sp ** 2
        v = E_Y - t[:, 1:2] * t
        nv = np.linalg.norm(v, axis=1)[:, None]
        n1 = v / nv
        dv = -(dt[:, 1:2] * t + t[:, 1:2] * dt)
        dn1 = (dv - n1 * np.sum(n1 * dv, axis=1, keepdims=True)) / nv
        n2 = cross(t, n1)
        dn2 = cross(dt, n1) + cross(t, dn1)
        return t, np.stack([n1, n2], axis=-1), np.stack([dn1, dn2], axis=-1)


# -- results ------------------------------------------------------------------------------------
def misfit_scale(chi2: float, limit: float, dof: int) -> float:
    """Return χ²/dof for a shape χ² above its test's limit (at least 1), else 1."""
    return 1.0 if chi2 <= limit else max(1.0, float(chi2) / dof)


@dataclass
class FoundContact:
    """One contact found (SI, prb_base)."""

    arc_length: float                 # m
    arc_length_sigma: float           # m
    point: np.ndarray                 # (3,) m, the chain's point P(s)
    point_covariance: np.ndarray      # (3, 3) m²
    force: np.ndarray                 # (3,) N on the tube, in its normal plane
    force_covariance: np.ndarray      # (3, 3) N²
    lateral: np.ndarray               # (2,) N: the force in `normal`
    lateral_covariance: np.ndarray    # (2, 2) N² (arc length profiled)
    normal: np.ndarray                # (3, 2): N(s), the tube's normal plane at s
    evidence: float                   # Δχ² of the fit without it (refit); nan: a known contact
    detection_limit: float            # N: (δ λ_max(Σ_λ|s))^½ at its arc length, any direction
    direction_limit: float            # N: (c / ûᵀ Σ_λ|s⁻¹ û)^½ in its force's direction û
    known: bool = False               # a given contact (ContactPrior), not one found


@dataclass
class DetectionLimit:
    """The lateral force (N) a contact at arc length s is found with probability `power`."""

    arc_lengths: np.ndarray           # (G,) m
    forces: np.ndarray                # (G,) N; inf where a contact there is not observable
    threshold: float                  # c, the χ² gain it must give
    power: float = 0.95               # the probability of its χ² gain exceeding c at the limit
    noncentrality: float = math.nan   # δ: its expected χ² gain at the limit (Fᵀ I F = δ)

    def __call__(self, s):
        """Return the limit (N) at arc lengths s (linear between the grid's points)."""
        return np.interp(s, self.arc_lengths, self.forces)


@dataclass
class ContactSearchResult:
    """The contacts found in one frame, with what decided their number."""

    contacts: list                    # FoundContact, base to tip: the contacts found
    count: int                        # how many were found
    criterion: list                   # per count tried: dict(count, chi2, delta_chi2, bic, ...)
    detection_limit: DetectionLimit
    threshold: float                  # c = χ²₃⁻¹(1 − α)
    theta: np.ndarray                 # (n_dof,) rad
    joint_positions: np.ndarray       # (n_pts, 3) m
    registration: np.ndarray          # (7,) the tracked shape's offset (m), rotation (rad), arc
    #                                   shift (m)
    chi2: float                       # shape residuals' χ² of the chosen fit
    n_residuals: int                  # shape residuals (3 per tracked point)
    chi2_limit: float                 # the goodness-of-fit test's: χ²_(n_e − n_p) at 1 − α
    dof: int                          # n_e − n_p: the shape χ²'s degrees of freedom
    candidates: list                  # rejected candidates: dict(arc_length, force, reason, ...)
    converged: bool
    solve_time: float                 # s
    known: list = dataclasses.field(default_factory=list)   # FoundContact of the given ones,
    #                                                          base to tip

    @property
    def fits(self) -> bool:
        """Whether the tracked shape fits the model with the contacts found (its χ² test)."""
        return bool(self.chi2 <= self.chi2_limit)

    @property
    def misfit_scale(self) -> float:
        """
        Return the covariance scale of a shape that fails its χ² test: χ²/(n_e − n_p), else 1.

        The reduced χ² (Birge ratio): the scale by which the shape's noise would have to be
        larger for the fit's residuals to be the noise's. Its contacts' covariances times it are
        what the shape tells of them when the model or the inputs are off by that much.
        """
        return misfit_scale(self.chi2, self.chi2_limit, self.dof)

    @property
    def distal_load(self) -> dict | None:
        """
        Return the load at the distal bound that explains the shape but is not reported, or None.

        The best fit that held a contact at the search's distal bound (not a candidate: the
        model's error near the magnet looks like a load there), when its shape χ² is below the
        chosen fit's by more than the count's threshold: dict(arc_length (m), force (N, its
        lateral size), chi2, count: that fit's contacts, the held one with them). A real load at
        the tip end, or the model's error: its size tells.
        """
        held = [c for c in self.criterion if c.get('distal_bound')
                and c['chi2'] < self.chi2 - self.threshold]
        if not held:
            return None
        best = min(held, key=lambda c: c['chi2'])
        return dict(arc_length=best['distal_arc_length'], force=best['distal_force'],
                    chi2=best['chi2'], count=best['count'])

    @property
    def distal_load_note(self) -> str:
        """Say the unreported load at the distal bound (:attr:`distal_load`); '' if none."""
        held = self.distal_load
        if held is None:
            return ''
        n = held['count']
        return (f'; a load of {held["force"] * 1e3:.1f} mN held at the distal bound '
                f'({held["arc_length"] * 1e3:.1f} mm{f", beside {n - 1} more" if n > 1 else ""}) '
                f'fits with χ² {held["chi2"]:.0f} and is not reported: a load at the tip end '
                "and the model's error near the magnet look the same")

    @property
    def arc_lengths(self) -> np.ndarray:
        return np.array([c.arc_length for c in self.contacts])

    @property
    def forces(self) -> np.ndarray:
        return np.array([c.force for c in self.contacts]).reshape(-1, 3)


@dataclass
class _Frame:
    """One frame's fixed data."""

    meas: Measurements
    curve: TrackedCurve
    targets: np.ndarray     # (n, 3)
    arcs: np.ndarray        # (n,) the tracked points' arc lengths before the shift
    weight: float           # 1/m
    n_reg: int              # registration unknowns: offset (3), rotation (3), arc shift (1)
    shift_sigma: float      # m (0: no arc shift)
    mag: object


@dataclass
class _Fit:
    """A fit at given unknowns: Θ, residuals, reduced Jacobian, the pieces of the covariance."""

    lam: np.ndarray         # (K, 2) N
    s: np.ndarray           # (K,) m
    reg: np.ndarray         # (n_reg,) whitened
    theta: np.ndarray
    kin: object
    sens: object
    e: np.ndarray
    J: np.ndarray | None
    chi2: float             # total (with priors)
    chi2_shape: float
    pts: np.ndarray
    dP: np.ndarray | None = None      # (n_pts, n_dof, 3) ∂r_p/∂Θ
    dth: np.ndarray | None = None     # (n_dof, P) dΘ/dp
    N: np.ndarray | None = None
    dN: np.ndarray | None = None
    converged: bool = True
    mu: np.ndarray | None = None      # (K,) arc-length prior means (m) of the known contacts
    wt: np.ndarray | None = None      # (K,) their 1/σ (1/m); 0: a contact found (no prior)
    loads: object = None              # the equilibrium's loads at these unknowns
    chi2_bound: float | None = None   # a refinement stopped once a test was decided (settle)
    link: np.ndarray | None = None    # (n,) the tracked points' links
    d_reg: np.ndarray | None = None   # (n, 3, n_reg) ∂m'/∂registration of the tracked points

    @property
    def found(self) -> np.ndarray:
        """Tell which contacts the search added (True) and which were given (False)."""
        return self.wt == 0

    @property
    def K(self) -> int:
        return len(self.s)

    @property
    def p(self) -> np.ndarray:
        return np.concatenate([self.lam.ravel(), self.s, self.reg])


# -- the estimator --------------------------------------------------------------------------------
class ContactSearchEstimator:
    """Find 0..max_contacts contacts anywhere along the tube from one tracked shape."""

    def __init__(self, config: ManipulatorConfig, max_contacts: int = 2, n_segments: int = 4,
                 false_alarm: float = 1e-4, force_prior_sigma: float = 0.2,
                 arc_margin: float = 0.005, min_separation: float = 0.008,
                 grid_step: float = 0.001, curve_degree: int = 8, starts: int = 3,
                 arc_shift_sigma: float = 1e-3, max_iter: int = 40,
                 chi2_tol: float = 1e-9, scan_screen: float = 0.0, early_reject: float = 0.0,
                 distal_guard: bool = True, unresolved_force_sigma: float = 0.01,
                 power: float = 0.95, options: SolverOptions | None = None):
        if max_contacts < 0 or n_segments < 1:
            raise ValueError('max_contacts must be ≥ 0 and n_segments ≥ 1')
        flex = config.rod.length - config.magnet_length
        cuts = flex * np.arange(1, n_segments) / n_segments
        # the chain's segments: equal, not at the contacts (FusedEstimator's bookkeeping)
        self.config = dataclasses.replace(config, contact_arc_lengths=tuple(map(float, cuts)))
        self.options = options or SolverOptions()
        self.fused = FusedEstimator(self.config, self.options)
        self.chain = ch = self.fused.chain
        self.arc = np.concatenate([[0.0], np.cumsum(ch.link_len)])     # joint points' arcs
        self.weight = self.config.tube_weight(ch)
        self.max_contacts = int(max_contacts)
        self.false_alarm = float(false_alarm)
        self.threshold = float(chi2_dist.ppf(1.0 - false_alarm, 3))
        if not 0.0 < power < 1.0:
            raise ValueError(f'power must be in (0, 1), got {power}')
        # the stated limit: the force whose χ² gain (noncentral χ²₂(δ) at its arc length,
        # δ = Fᵀ I F) exceeds c with probability `power`
        self.power = float(power)
        self.noncentrality = float(brentq(lambda d: ncx2.sf(self.threshold, 2, d) - power,
                                          1e-6, 100.0 * self.threshold + 100.0))
        self.force_prior_sigma = float(force_prior_sigma)
        self.bounds = (float(arc_margin), float(flex - arc_margin))
        self.min_separation = float(min_separation)
        self.grid = np.arange(self.bounds[0], self.bounds[1] + 1e-12, grid_step)
        self.curve_degree, self.starts, self.max_iter = int(curve_degree), int(starts), max_iter
        self.arc_shift_sigma = float(arc_shift_sigma)
        # a refinement ends when its undamped Gauss–Newton step's predicted χ² decrease is below
        # chi2_tol (absolute; 1e-3: the unknowns within about 0.05 σ of the optimum); one more
        # contact is tried only where the scan's linearised χ² gain reaches scan_screen × c
        # (0: always)
        self.chi2_tol, self.scan_screen = float(chi2_tol), float(scan_screen)
        # a candidate's refinement stops once even early_reject × its predicted remaining χ²
        # decrease cannot pass the count's test (0: never)
        self.early_reject = float(early_reject)
        # a found contact held at the distal bound is the model's form error near the magnet
        # standing in for a tip load, not a contact: such a fit is not a candidate
        self.distal_guard = bool(distal_guard)
        # the force prior of one more contact the count may not have resolved, whose load the
        # contacts found take up: their stated covariances include it (0: not included)
        if not (math.isfinite(unresolved_force_sigma) and unresolved_force_sigma >= 0):
            raise ValueError(f'unresolved_force_sigma must be ≥ 0, got {unresolved_force_sigma}')
        self.unresolved_force_sigma = float(unresolved_force_sigma)

    # -- geometry of a contact --------------------------------------------------------------------
    def locate(self, s):
        """Return (link, offset) of arc lengths s on the chain (NL: the rigid magnet)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        NL = len(self.arc) - 1
        link = np.clip(np.searchsorted(self.arc, s, side='right') - 1, 0, NL - 1)
        if self.config.magnet_length:
            link = np.where(s > self.arc[-1], NL, link)
        offset = s - np.where(link < NL, self.arc[np.minimum(link, NL - 1)], self.arc[-1])
        return link.astype(np.int64), offset

    def split_forces(self, s, F) -> np.ndarray:
        """
        Return forces F (K, 3) at arc lengths s (K,) as forces at the joint points (n_pts, 3).

        (1 − w) F at r_l and w F at r_(l+1): exactly the torques of F at P(s) on link l.
        """
        npt = len(self.arc)
        W = np.zeros((npt, 3)) if self.weight is None else np.array(self.weight, dtype=float)
        link, off = self.locate(s)
        w = off / self.chain.link_len[link]
        np.add.at(W, link, (1.0 - w)[:, None] * F)
        np.add.at(W, link + 1, w[:, None] * F)
        return W

    def loads(self, fr: _Frame, s, F) -> Loads:
        """Return the loads: the magnet, the tube's weight, the contact forces F (K, 3) at s."""
        W = self.split_forces(s, F) if len(s) else self.weight
        return Loads(magnet=fr.mag, point_forces=W)

    def contact_points(self, kin, s):
        """Return P(s) (K, 3), the tangents x_l (K, 3) and the moving dofs' mask (K, n_dof)."""
        link, off = self.locate(s)
        frames = kin.link_frames[0]
        x = frames[np.minimum(link, len(frames) - 1), :, 0]
        P = kin.joints[0][link] + off[:, None] * x
        return P, x, self.fused.moves[link + 1]

    def contact_columns(self, kin, s, lam, N, dN):
        """
        Return ∂g/∂λ (n_dof, 2K) and ∂g/∂s (n_dof, K) of the unscaled equilibrium rows.

        ∂g_i/∂λ_k = −(a_i × (P_k − r_i))ᵀ N_k; ∂g_i/∂s_k = −(a_i × x_l)·F_k − (a_i × (P_k − r_i))
        · N'_k λ_k; zero for the dofs distal to s_k.
        """
        A, Q = kin.axes[0], kin.origins[0]
        P, x, mask = self.contact_points(kin, s)
        lever = cross(A[None], P[:, None, :] - Q[None]) * mask[:, :, None]       # (K, n, 3)
        turn = cross(A[None], x[:, None, :]) * mask[:, :, None]
        F = np.einsum('kij,kj->ki', N, lam)
        dF = np.einsum('kij,kj->ki', dN, lam)
        n = self.chain.n_dof
        d_lam = -np.einsum('kni,kij->nkj', lever, N).reshape(n, -1)
        d_s = -(np.einsum('kni,ki->nk', turn, F) + np.einsum('kni,ki->nk', lever, dF))
        return d_lam, d_s

    # -- the frame --------------------------------------------------------------------------------
    def frame(self, meas: Measurements, arc_lengths=None) -> _Frame:
        """Return the frame's fixed data (checks the measurements)."""
        if meas.contacts:
            raise ValueError('the contact search takes no contact measurements')
        P = np.asarray(meas.tracked_shape, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 5 or not np.all(np.isfinite(P)):
            raise ValueError('the contact search needs a tracked shape of at least 5 3D points')
        if not (math.isfinite(meas.shape_sigma) and meas.shape_sigma > 0):
            raise ValueError(f'tracked shape sigma must be positive, got {meas.shape_sigma}')
        curve = TrackedCurve.fit(P, self.curve_degree, arc_lengths)
        n_reg = 3 * (meas.shape_offset_sigma > 0) + 3 * (meas.shape_rotation_sigma > 0) + (
            self.arc_shift_sigma > 0)
        mag = self.config.magnet(meas.field, meas.gradient) if meas.magnet else None
        return _Frame(meas, curve, P, curve.point_arcs, FusedEstimator.shape_weight(meas), n_reg,
                      self.arc_shift_sigma, mag)

    def _registered(self, fr: _Frame, reg):
        """Return m' = m + t + ω × m and ∂m'/∂reg (n, 3, n_reg)."""
        m, cols, i = fr.targets, [], 0
        out = m.copy()
        meas = fr.meas
        if meas.shape_offset_sigma > 0:
            out = out + reg[i:i + 3] * meas.shape_offset_sigma
            cols.append(np.broadcast_to(np.eye(3) * meas.shape_offset_sigma, (len(m), 3, 3)))
            i += 3
        if meas.shape_rotation_sigma > 0:
            w = reg[i:i + 3] * meas.shape_rotation_sigma
            out = out + cross(np.broadcast_to(w, m.shape), m)
            cols.append(-skew(m) * meas.shape_rotation_sigma)      # ∂(ω × m)/∂ω = −[m]×
        d = np.concatenate(cols, axis=2) if cols else np.zeros((len(m), 3, 0))
        return out, d

    # -- one fit ----------------------------------------------------------------------------------
    def evaluate(self, fr: _Frame, lam, s, reg, theta0=None, jacobian: bool = True, mu=None,
                 wt=None) -> _Fit | None:
        """
        Return the fit at (λ (K, 2), s (K,), registration): Θ, e and J; None if unsolved.

        `mu`, `wt` (K,): the known contacts' arc-length priors (wt = 1/σ; 0 for a found one).
        """
        ch = self.chain
        lam = np.asarray(lam, dtype=float).reshape(-1, 2)
        s = np.asarray(s, dtype=float).reshape(-1)
        reg = np.asarray(reg, dtype=float).reshape(-1)
        K = len(s)
        mu = np.zeros(K) if mu is None else np.asarray(mu, dtype=float)
        wt = np.zeros(K) if wt is None else np.asarray(wt, dtype=float)
        if K:
            _, N, dN = fr.curve.frame(s)
        else:
            N, dN = np.zeros((0, 3, 2)), np.zeros((0, 3, 2))
        F = np.einsum('kij,kj->ki', N, lam)
        loads = self.loads(fr, s, F)
        sol = solve(ch, loads, x0=None if theta0 is None else np.asarray(theta0)[None],
                    options=self.options)
        if not sol.converged[0] and theta0 is not None:
            sol = solve(ch, loads, options=self.options)
        if not sol.converged[0]:
            return None
        theta = sol.theta[0]
        kin = sol.kin
        shift = reg[-1] * fr.shift_sigma if fr.shift_sigma > 0 else 0.0
        link, off = self.locate(fr.arcs + shift)
        pts = self.fused.chain_points(kin, link, off)
        m_reg, d_reg = self._registered(fr, reg)       # (d_reg: the Jacobian's, kept)
        w = fr.weight
        es = (w * (pts - m_reg)).ravel()
        e = np.concatenate([es, lam.ravel() / self.force_prior_sigma, wt * (s - mu), reg])
        fit = _Fit(lam, s, reg, theta, kin, None, e, None, float(e @ e), float(es @ es), pts,
                   N=N, dN=dN, mu=mu, wt=wt, loads=loads, link=link, d_reg=d_reg)
        if jacobian:
            self.jacobian(fr, fit)
        return fit

    def jacobian(self, fr: _Frame, fit: _Fit) -> None:
        """Fill `fit`'s sensitivity and reduced Jacobian J = de/dp (Θ on the manifold)."""
        ch, n = self.chain, self.chain.n_dof
        K, kin, lam, s, N, dN, link = fit.K, fit.kin, fit.lam, fit.s, fit.N, fit.dN, fit.link
        fit.sens = sens = EquilibriumSensitivity(ch, fit.loads, fit.theta[None])
        pts, e, wt, w = fit.pts, fit.e, fit.wt, fr.weight
        d_reg = fit.d_reg
        A, Q = kin.axes[0], kin.origins[0]
        fit.dP = cross(A[None], pts[:, None, :] - Q[None]) * self.fused.moves[link + 1][..., None]
        nP = 3 * K + fr.n_reg
        J = np.zeros((len(e), nP))
        npts = len(pts)
        if K:
            d_lam, d_s = self.contact_columns(kin, s, lam, N, dN)
            fit.dth = sens.sensitivity(np.hstack([d_lam, d_s])[None], singular='lstsq')[0]
            J[:3 * npts, :3 * K] = w * np.einsum('pik,ij->pkj', fit.dP, fit.dth).reshape(
                3 * npts, 3 * K)
            J[3 * npts:3 * npts + 2 * K, :2 * K] = np.eye(2 * K) / self.force_prior_sigma
            J[3 * npts + 2 * K:3 * npts + 3 * K, 2 * K:3 * K] = np.diag(wt)
        else:
            fit.dth = np.zeros((n, 0))
        if fr.n_reg:
            nr = d_reg.shape[2]
            J[:3 * npts, 3 * K:3 * K + nr] = -w * d_reg.reshape(3 * npts, nr)
            if fr.shift_sigma > 0:        # r(s_p + δ): ∂r/∂δ = x of the point's link
                frames = kin.link_frames[0]
                J[:3 * npts, -1] = w * fr.shift_sigma * frames[np.minimum(
                    link, len(frames) - 1), :, 0].ravel()
            J[3 * npts + 3 * K:, 3 * K:] = np.eye(fr.n_reg)
        fit.J = J

    def _project(self, s: np.ndarray, lam: np.ndarray, mu=None, wt=None):
        """
        Return s in the bounds, ordered and min_separation apart.

        λ and the priors (mu, wt) follow their contact: returns (s, λ, mu, wt).
        """
        K = len(s)
        mu = np.zeros(K) if mu is None else np.asarray(mu, dtype=float)
        wt = np.zeros(K) if wt is None else np.asarray(wt, dtype=float)
        order = np.argsort(s, kind='stable')
        s, lam, mu, wt = np.clip(s[order], *self.bounds), lam[order], mu[order], wt[order]
        for k in range(1, len(s)):
            s[k] = max(s[k], s[k - 1] + self.min_separation)
        for k in range(len(s) - 1, -1, -1):
            top = self.bounds[1] if k == len(s) - 1 else s[k + 1] - self.min_separation
            s[k] = min(s[k], top)
        return s, lam, mu, wt

    def refine(self, fr: _Frame, lam, s, reg, theta0=None, mu=None, wt=None,
               target: float | None = None, settle: float | None = None) -> _Fit | None:
        """
        Levenberg–Marquardt on χ² over (λ, s, registration), Θ on the equilibrium manifold.

        `mu`, `wt`: the known contacts' arc-length priors (:meth:`evaluate`). `target`: the χ²
        the fit must get below to be of use (a candidate contact's test); with `early_reject`
        r > 0 the refinement gives up (not converged) from its third step on when even r times
        the decrease its Gauss–Newton model still predicts would leave χ² above it. `settle`
        (with early_reject): the χ² whose side decides a test (a drop-one refit's): the
        refinement stops once χ² is below it, or, from its third step on, once χ² less r times
        the predicted decrease is still above it; the fit's `chi2_bound` is then χ² (below) or
        that lower bound (above).
        """
        lam = np.asarray(lam, dtype=float).reshape(-1, 2)
        s, lam, mu, wt = self._project(np.asarray(s, dtype=float).reshape(-1), lam, mu, wt)
        fit = self.evaluate(fr, lam, s, reg, theta0, mu=mu, wt=wt)
        if fit is None:
            return None
        K, mu = fit.K, 1e-4
        fit.converged = False
        for it in range(self.max_iter):
            J, e = fit.J, fit.e
            if J.shape[1] == 0:
                fit.converged = True
                break
            H, g = J.T @ J, J.T @ e
            d = np.diag(H) + 1e-12 * max(float(np.max(np.diag(H))), 1e-300)
            free = np.ones(len(g), dtype=bool)
            gn = self._step(H, g, d, 1e-12, free)
            held = self._held_at_bounds(fit.s, gn[2 * K:3 * K])
            if held.any():          # an arc length at its bound that the step pushes out of it
                free[2 * K:3 * K] = ~held
                gn = self._step(H, g, d, 1e-12, free)
            if -g @ gn < self.chi2_tol:             # GN-predicted χ² decrease (Newton decrement)
                fit.converged = True
                break
            low = fit.chi2 + self.early_reject * (g @ gn)      # (g·gn = −the decrement)
            if target is not None and self.early_reject and it >= 2 and low > target:
                break                               # hopeless for the test it is for
            if settle is not None and self.early_reject and (
                    fit.chi2 < settle or (it >= 2 and low > settle)):
                fit.chi2_bound = fit.chi2 if fit.chi2 < settle else low
                break                               # the test's outcome is known
            for _ in range(12):
                p = fit.p + self._step(H, g, d, mu, free)
                s1, lam1, mu1, wt1 = self._project(p[2 * K:3 * K], p[:2 * K].reshape(K, 2),
                                                   fit.mu, fit.wt)
                f1 = self.evaluate(fr, lam1, s1, p[3 * K:], fit.theta, jacobian=False, mu=mu1,
                                   wt=wt1)
                if f1 is not None and f1.chi2 < fit.chi2:
                    mu = max(mu / 4.0, 1e-9)
                    self.jacobian(fr, f1)       # (a rejected trial needs none)
                    break
                mu *= 8.0
            else:
                break
            done = fit.chi2 - f1.chi2 < 1e-9 * (1.0 + f1.chi2)
            fit = f1
            if done:
                fit.converged = True
                break
        return fit

    @staticmethod
    def _step(H, g, d, damping: float, free) -> np.ndarray:
        """Return the damped Gauss–Newton step of the `free` unknowns (the others held: 0)."""
        A = H + damping * np.diag(d)
        if free.all():                  # the usual step: no copy of the system
            try:
                return np.linalg.solve(A, -g)
            except np.linalg.LinAlgError:
                return np.linalg.lstsq(A, -g, rcond=None)[0]
        step = np.zeros(len(g))
        A = A[np.ix_(free, free)]
        try:
            step[free] = np.linalg.solve(A, -g[free])
        except np.linalg.LinAlgError:
            step[free] = np.linalg.lstsq(A, -g[free], rcond=None)[0]
        return step

    def _held_at_bounds(self, s: np.ndarray, ds: np.ndarray) -> np.ndarray:
        """
        Tell which arc lengths sit at the search's range's end that the step `ds` would pass.

        Such an arc length is held there for the step (an active bound): the projection would
        undo its share of the step, so the step of the others is the one of them alone, and the
        step's predicted decrease, the test of convergence, is that of what can still move.
        """
        lo, hi = self.bounds
        tol = 1e-12 + 1e-9 * (hi - lo)
        return ((s >= hi - tol) & (ds > 0.0)) | ((s <= lo + tol) & (ds < 0.0))

    # -- the scan and the detection limit --------------------------------------------------------
    def scan(self, fr: _Frame, fit: _Fit, grid=None, columns=None):
        """
        Linearised fit of one more contact at every grid arc length, given `fit`.

        Returns (grid (G,), χ² gain (G,), λ (G, 2), F_lim (G,) N): the present unknowns are
        profiled out (the new columns made orthogonal to the reduced Jacobian's).
        """
        grid = self.grid if grid is None else np.asarray(grid, dtype=float)
        G = len(grid)
        As = self.new_contact_columns(fr, fit, grid) if columns is None else columns
        if fit.J is not None and fit.J.shape[1]:
            Qj, _ = np.linalg.qr(fit.J)
            As = As - Qj @ (Qj.T @ As)
        b = (As.T @ fit.e).reshape(G, 2)
        Ai = As.T.reshape(G, 2, -1)
        info = Ai @ np.swapaxes(Ai, 1, 2)                                          # (G, 2, 2)
        reg = info + np.eye(2) / self.force_prior_sigma ** 2
        lam = -np.linalg.solve(reg, b[..., None])[..., 0]
        gain = -np.einsum('gi,gi->g', b, lam)
        wmin = np.linalg.eigvalsh(info)[:, 0]
        with np.errstate(divide='ignore'):
            limit = np.where(wmin > 0, np.sqrt(self.noncentrality / np.maximum(wmin, 1e-300)),
                             np.inf)
        return grid, gain, lam, limit

    def new_contact_columns(self, fr: _Frame, fit: _Fit, grid) -> np.ndarray:
        """
        Return ∂e/∂λ (n_e, 2G) of one more contact at each arc length of `grid`, given `fit`.

        The whitened residuals' response on the equilibrium manifold (dΘ/dλ by the implicit
        function theorem), its two columns per arc length in the order of N(s); the present
        unknowns held (their rows of e, the priors, do not move).
        """
        G, n = len(grid), self.chain.n_dof
        _, N, _ = fr.curve.frame(grid)
        A, Q = fit.kin.axes[0], fit.kin.origins[0]
        P, _, mask = self.contact_points(fit.kin, grid)
        lever = cross(A[None], P[:, None, :] - Q[None]) * mask[:, :, None]
        dG = -np.einsum('kni,kij->nkj', lever, N).reshape(n, 2 * G)
        dth = fit.sens.sensitivity(dG[None], singular='lstsq')[0]
        npts = len(fit.pts)
        As = np.zeros((len(fit.e), 2 * G))
        As[:3 * npts] = fr.weight * np.einsum('pik,ij->pkj', fit.dP, dth).reshape(3 * npts, -1)
        return As

    def one_more(self, fr: _Frame, fit: _Fit, grid, sigma: float, noise_scale: float = 1.0,
                 columns=None):
        """
        Return the linearised fit of one more contact at each arc length of `grid`, given `fit`.

        Its force has the prior N(0, σ² I₂). With A = ∂e/∂λ at s, B = Σ_p Jᵀ A, A⊥ = A − J B,
        M = A⊥ᵀ A⊥ / k + I/σ², b = A⊥ᵀ e / k (k = `noise_scale`: the shape's noise taken k^½
        times its stated; Σ_p is then k Σ_p, B unchanged), the joint fit of p and the new λ
        gives

            δp(s) = B M⁻¹ b,   Σ_p|s = Σ_p + B M⁻¹ Bᵀ                     (Woodbury)

        and its Bayes factor against no more contact (the Gaussian marginal likelihood ratio)
        ln BF(s) = ½ bᵀ M⁻¹ b − ½ ln det(I + σ² A⊥ᵀ A⊥ / k). Returns (δp (G, P),
        B M⁻¹ Bᵀ (G, P, P), ln BF (G,)). `columns`: A at `grid`, when already at hand.
        """
        grid = np.asarray(grid, dtype=float)
        G, P = len(grid), fit.J.shape[1]
        A = self.new_contact_columns(fr, fit, grid) if columns is None else columns  # (E, 2G)
        B = self.covariance(fit) @ (fit.J.T @ A)                                  # (P, 2G)
        Ai = (A - fit.J @ B).T.reshape(G, 2, -1)
        info = Ai @ np.swapaxes(Ai, 1, 2) / noise_scale                            # (G, 2, 2)
        b = Ai @ fit.e / noise_scale                                               # (G, 2)
        Minv = np.linalg.inv(info + np.eye(2) / sigma ** 2)
        x = np.einsum('gij,gj->gi', Minv, b)
        log_bf = 0.5 * np.einsum('gi,gi->g', b, x) \
            - 0.5 * np.linalg.slogdet(np.eye(2) + sigma ** 2 * info)[1]
        Bg = B.T.reshape(G, 2, P)
        return (np.einsum('gip,gi->gp', Bg, x), np.einsum('gip,gij,gjq->gpq', Bg, Minv, Bg),
                log_bf)

    def unresolved_covariance(self, fr: _Frame, fit: _Fit, noise_scale: float = 1.0,
                              columns=None) -> np.ndarray:
        """
        Return what Σ_p gains from one more contact the search may not have resolved.

        A contact the count does not accept still loads the tube, and the contacts found take up
        its load (a contact 10 mm proximal to one found pulls it towards itself). One more
        contact, its force of prior N(0, σ_u² I₂) (σ_u = `unresolved_force_sigma`), at an arc
        length at least `min_separation` from those of `fit` (:meth:`one_more`): with prior ½
        on one more (uniform over the grid's free arc lengths) and ½ on none, the mixture's
        covariance about the fit's own p is Σ_p + Σ_s w_s (B M⁻¹ Bᵀ + δp δpᵀ), w_s the
        posterior weights (∝ BF(s)/G, none ∝ 1). Returned: the sum, zeros when σ_u is 0, when
        the fit has `max_contacts` contacts found, or when no arc length is free.
        `noise_scale`: the shape's noise taken k^½ times its stated (:meth:`one_more`);
        `columns`: :meth:`new_contact_columns` along the estimator's grid, when at hand.
        """
        P = 0 if fit.J is None else fit.J.shape[1]
        su = self.unresolved_force_sigma
        if su <= 0 or P == 0 or int(np.sum(fit.found)) >= self.max_contacts:
            return np.zeros((P, P))
        free = (np.all(np.abs(self.grid[:, None] - fit.s[None]) >= self.min_separation, axis=1)
                if fit.K else np.ones(len(self.grid), bool))
        if not free.any():
            return np.zeros((P, P))
        if columns is not None:
            columns = columns.reshape(len(columns), -1, 2)[:, free].reshape(len(columns), -1)
        dp, cov, log_bf = self.one_more(fr, fit, self.grid[free], su, noise_scale, columns)
        log_w = np.append(log_bf - math.log(len(log_bf)), 0.0)                    # none: last
        w = np.exp(log_w - np.max(log_w))
        w = w[:-1] / np.sum(w)
        return np.einsum('g,gpq->pq', w, cov) + np.einsum('g,gp,gq->pq', w, dp, dp)

    def _starts(self, grid, gain, lam, taken):
        """
        Return up to `starts` (s, λ) at the scan's best local maxima, apart from `taken`.

        A maximum is local over the arc lengths at least `min_separation` from `taken`: the edge
        of a contact's exclusion is one when the gain rises towards it (the gain beside a contact
        found often falls away from it, with no interior maximum).
        """
        taken = np.asarray(list(taken), dtype=float)
        free = np.all(np.abs(grid[:, None] - taken[None]) >= self.min_separation, axis=1) \
            if len(taken) else np.ones(len(grid), bool)
        out = []
        for i in np.argsort(-gain):
            if len(out) >= self.starts:
                break
            if not free[i] or any(abs(grid[i] - s) < self.min_separation for s, _ in out):
                continue
            if any(gain[i] < gain[j] for j in (i - 1, i + 1) if 0 <= j < len(grid) and free[j]):
                continue
            lm = lam[i]
            big = np.linalg.norm(lm)
            if big > 5 * self.force_prior_sigma:        # a poor linearisation: bounded start
                lm = lm * (5 * self.force_prior_sigma / big)
            out.append((float(grid[i]), lm))
        return out

    # -- covariance -------------------------------------------------------------------------------
    def covariance(self, fit: _Fit) -> np.ndarray:
        """Return Σ_p = (JᵀJ)⁻¹ (Gauss–Newton on the equilibrium manifold, priors included)."""
        if fit.J is None or fit.J.shape[1] == 0:
            return np.zeros((0, 0))
        return np.linalg.pinv(fit.J.T @ fit.J, hermitian=True)

    def _contacts(self, fit: _Fit, evidence, unresolved=None) -> list:
        """
        Return every contact of `fit` (FoundContact; `evidence` of the found ones, in order).

        `unresolved`: a covariance added to Σ_p (:meth:`unresolved_covariance`) for the
        contacts' stated covariances; their detection limits are the fit's own.
        """
        S = self.covariance(fit)
        if unresolved is not None:
            S = S + unresolved
        ev = np.full(fit.K, math.nan)
        ev[fit.found] = evidence
        K = fit.K
        P, x, mask = self.contact_points(fit.kin, fit.s)
        A, Q = fit.kin.axes[0], fit.kin.origins[0]
        out = []
        for k in range(K):
            cols = [2 * k, 2 * k + 1, 2 * K + k]
            D = np.column_stack([fit.N[k], fit.dN[k] @ fit.lam[k]])               # ∂F/∂(λ_k, s_k)
            Sk = S[np.ix_(cols, cols)]
            dPk = cross(A, P[k][None] - Q) * mask[k][:, None]                      # (n, 3)
            Jp = dPk.T @ fit.dth
            Jp[:, 2 * K + k] += x[k]
            Jp = np.pad(Jp, ((0, 0), (0, S.shape[0] - Jp.shape[1])))
            Sl = Sk[:2, :2]
            # the limit at its arc length: λ_k's covariance with s_k held, the others profiled
            keep = [i for i in range(S.shape[0]) if i != 2 * K + k]
            Hs = fit.J[:, keep].T @ fit.J[:, keep]
            Ss = np.linalg.pinv(Hs, hermitian=True)[2 * k:2 * k + 2, 2 * k:2 * k + 2]
            u = fit.lam[k] / max(float(np.linalg.norm(fit.lam[k])), 1e-300)
            info_u = float(u @ np.linalg.pinv(Ss, hermitian=True) @ u)
            out.append(FoundContact(
                arc_length=float(fit.s[k]), arc_length_sigma=float(math.sqrt(max(Sk[2, 2], 0))),
                point=P[k].copy(), point_covariance=Jp @ S @ Jp.T,
                force=fit.N[k] @ fit.lam[k], force_covariance=D @ Sk @ D.T,
                lateral=fit.lam[k].copy(), lateral_covariance=Sl, normal=fit.N[k].copy(),
                evidence=float(ev[k]), known=bool(fit.wt[k] > 0),
                detection_limit=float(math.sqrt(self.noncentrality
                                                * max(np.linalg.eigvalsh(Ss)[-1], 0.0))),
                direction_limit=(float(math.sqrt(self.threshold / info_u)) if info_u > 0
                                 else math.inf)))
        return out

    def _drop_one(self, fr: _Frame, fit: _Fit, base: _Fit | None = None) -> np.ndarray:
        """
        Return each found contact's Δχ²: the refit without it minus the fit with it.

        `base`: the fit with no contact found (that of a single found contact's drop).
        """
        found = np.flatnonzero(fit.found)
        if base is not None and len(found) == 1:
            return np.array([base.chi2 - fit.chi2])
        out = []
        for k in found:
            # (early_reject: stopped once the test Δχ² > c is decided; then Δχ² is a bound:
            # above c, the smallest the refit's Gauss–Newton model allows; below, its present)
            f = self._without(fr, fit, k, settle=fit.chi2 + self.threshold)
            chi2 = None if f is None else f.chi2 if f.chi2_bound is None else f.chi2_bound
            out.append(np.inf if f is None else chi2 - fit.chi2)
        return np.array(out)

    def _without(self, fr: _Frame, fit: _Fit, k: int, settle=None) -> _Fit | None:
        """Return the refit of `fit` without its contact k (`settle`: :meth:`refine`)."""
        keep = np.arange(fit.K) != k
        return self.refine(fr, fit.lam[keep], fit.s[keep], fit.reg, fit.theta, fit.mu[keep],
                           fit.wt[keep], settle=settle)

    def _at_distal_bound(self, fit: _Fit) -> bool:
        """Tell whether a found contact of `fit` is held at the distal bound (distal_guard)."""
        return self.distal_guard and bool(np.any(
            fit.found & (fit.s >= self.bounds[1] - DISTAL_TOL)))

    def _weak(self, contacts) -> list:
        """Return the found contacts whose force is below their limit in its direction."""
        return [ct for ct in contacts
                if not ct.known and np.linalg.norm(ct.lateral) < ct.direction_limit]

    @staticmethod
    def known_contacts(known) -> list:
        """Return `known` as ContactPrior (each a ContactPrior, an arc length or (s, sigma))."""
        out = []
        for k in known:
            if isinstance(k, ContactPrior):
                out.append(k)
            elif np.ndim(k) == 0:
                out.append(ContactPrior(float(k)))
            else:
                out.append(ContactPrior(*map(float, k)))
        return out

    def check_known(self, known: list) -> None:
        """Refuse (ValueError) known contacts outside the search's range or too close."""
        lo, hi = self.bounds
        s = sorted(k.arc_length for k in known)
        for k in known:
            if not lo <= k.arc_length <= hi:
                raise ValueError(f'a known contact at {k.arc_length * 1e3:.4g} mm is outside '
                                 f'{lo * 1e3:.4g}–{hi * 1e3:.4g} mm of the flexible tube')
        if any(b - a < self.min_separation for a, b in zip(s, s[1:])):
            raise ValueError(f'known contacts must be at least {self.min_separation * 1e3:.3g} mm '
                             'apart')

    def _warm(self, fr: _Frame, base: _Fit, starts):
        """
        Return (fit, Δχ² per found contact) from the warm starts, or None if none holds.

        All starts refined together, then the weakest whose drop-one Δχ² is ≤ c (or whose force
        is below its limit) dropped and the rest refitted, until every one passes.
        """
        st = []
        for s, lm in starts:
            lm = np.asarray(lm, dtype=float).ravel()
            if len(lm) == 3:                # a force (prb_base): its part in the normal plane
                lm = fr.curve.frame(float(s))[1][0].T @ lm
            st.append((float(s), lm.reshape(2)))
        if not st:
            return None
        fit = self.refine(fr, np.vstack([base.lam] + [lm[None] for _, lm in st]),
                          np.append(base.s, [s for s, _ in st]), base.reg, base.theta,
                          np.append(base.mu, np.zeros(len(st))),
                          np.append(base.wt, np.zeros(len(st))))
        while fit is not None and np.any(fit.found):
            drop = self._drop_one(fr, fit, base)
            mine = [ct for ct in self._contacts(fit, drop) if not ct.known]
            weak = {id(ct) for ct in self._weak(mine)}
            tip = self.bounds[1] - DISTAL_TOL if self.distal_guard else math.inf
            bad = [i for i, ct in enumerate(mine) if drop[i] <= self.threshold or id(ct) in weak
                   or ct.arc_length >= tip]
            if not bad:
                return fit, drop
            worst = min(bad, key=lambda i: drop[i])
            fit = self._without(fr, fit, int(np.flatnonzero(fit.found)[worst]))
        return None

    # -- the search -------------------------------------------------------------------------------
    def estimate(self, meas: Measurements, arc_lengths=None, known=(),
                 starts=()) -> ContactSearchResult:
        """
        Return the contacts of one frame.

        `arc_lengths`: the tracked points' arc lengths when the tracker knows them (markers);
        else those of the smooth fit of the tracked curve. `known`: contacts known to be there
        (ContactPrior, or an arc length, or (arc length, sigma)); their forces are estimated
        with the others and they are not counted. `starts`: (arc length, λ (2,) or a force (3,)
        N, prb_base) of contacts to start from (a warm start: a frame before's, a tracker's
        prediction).
        """
        t0 = time.perf_counter()
        fr = self.frame(meas, arc_lengths)
        known = self.known_contacts(known)
        self.check_known(known)
        n_e = 3 * len(fr.targets)
        c = self.threshold
        mu0 = np.array([k.arc_length for k in known])
        wt0 = np.array([ContactPrior(k.arc_length).weight for k in known])      # held
        fit = self.refine(fr, np.zeros((len(known), 2)), mu0, np.zeros(fr.n_reg), mu=mu0, wt=wt0)
        if fit is None:
            raise RuntimeError('the equilibrium without contacts found does not solve')
        n_known = len(known)
        criterion = [dict(count=0, chi2=fit.chi2_shape, objective=fit.chi2, delta_chi2=None,
                          bic=fit.chi2 + (3 * n_known + fr.n_reg) * math.log(n_e),
                          accepted=True)]
        candidates, evidence = [], np.zeros(0)
        converged = fit.converged
        warm = self._warm(fr, fit, list(starts)[:self.max_contacts])
        if warm is not None and warm[0].chi2_shape > self._chi2_limit(fr, warm[0]):
            warm = None
        if warm is not None:
            fit, evidence = warm
            converged = converged and fit.converged
            criterion.append(dict(count=int(np.sum(fit.found)), chi2=fit.chi2_shape,
                                  objective=fit.chi2, delta_chi2=None,
                                  drop_one=evidence.tolist(), warm_start=True,
                                  bic=fit.chi2 + (3 * fit.K + fr.n_reg) * math.log(n_e),
                                  accepted=True))
        ref = fit                       # the best fit with k − 1 contacts: the scan's base
        for k in range(int(np.sum(fit.found)) + 1, self.max_contacts + 1):
            grid, gain, lam, _ = self.scan(fr, ref)
            if self.scan_screen and np.max(gain, initial=0.0) < self.scan_screen * c:
                criterion.append(dict(count=k, chi2=None, objective=None,
                                      delta_chi2=float(np.max(gain, initial=0.0)),
                                      screened=True, accepted=False))
                break
            tries = [(np.vstack([ref.lam, l0]), np.append(ref.s, s0), np.append(ref.mu, 0.0),
                      np.append(ref.wt, 0.0))
                     for s0, l0 in self._starts(grid, gain, lam, ref.s)]
            best, guarded = None, None
            for lm, s0, mu, wt in tries:
                f = self.refine(fr, lm, s0, ref.reg, ref.theta, mu, wt, target=ref.chi2 - c)
                if f is None:
                    continue
                if self._at_distal_bound(f):
                    if guarded is None or f.chi2 < guarded.chi2:
                        guarded = f
                elif best is None or f.chi2 < best.chi2:
                    best = f
            if best is None:
                if guarded is None or ref.chi2 - guarded.chi2 <= c:
                    break
                # every fit with k contacts holds one at the distal bound, and it explains more
                # than c: k + 1 is tried from the best of them (its χ² is below the unheld
                # fits', so the test of contact k + 1 against it is conservative)
                tip = int(np.argmax(np.where(guarded.found, guarded.s, -np.inf)))
                criterion.append(dict(count=k, chi2=guarded.chi2_shape, objective=guarded.chi2,
                                      delta_chi2=float(ref.chi2 - guarded.chi2),
                                      distal_bound=True, accepted=False,
                                      distal_arc_length=float(guarded.s[tip]),
                                      distal_force=float(np.linalg.norm(guarded.lam[tip]))))
                ref = guarded
                continue
            delta = ref.chi2 - best.chi2
            drop = self._drop_one(fr, best) if k > 1 else np.array([delta])
            mine = [ct for ct in self._contacts(best, drop) if not ct.known]
            new = max(mine, key=lambda ct: min((abs(ct.arc_length - t) for t in fit.s),
                                               default=0.0))
            weak = self._weak(mine)
            ok = delta > c and np.all(drop > c) and not weak
            criterion.append(dict(count=k, chi2=best.chi2_shape, objective=best.chi2,
                                  delta_chi2=float(delta), drop_one=drop.tolist(),
                                  bic=best.chi2 + (3 * best.K + fr.n_reg) * math.log(n_e),
                                  accepted=bool(ok)))
            if not ok:
                reason = ('below the detection limit' if weak else
                          f'Δχ² {min(delta, float(np.min(drop))):.3g} ≤ {c:.3g}')
                candidates.append(dict(arc_length=new.arc_length,
                                       force=new.force.tolist(),
                                       force_norm=float(np.linalg.norm(new.lateral)),
                                       detection_limit=new.detection_limit,
                                       direction_limit=new.direction_limit,
                                       delta_chi2=float(delta), reason=reason))
                break
            fit, evidence, ref = best, drop, best
            converged = converged and best.converged
        free = [i for i, k in enumerate(known) if k.sigma > 0]
        if free:                            # the known contacts' arc lengths to their priors
            wt = fit.wt.copy()
            for i in free:
                wt[np.flatnonzero(fit.wt > 0)[i]] = known[i].weight
            f = self.refine(fr, fit.lam, fit.s, fit.reg, fit.theta, fit.mu, wt)
            if f is not None:
                fit, converged = f, converged and f.converged
        # the columns of one more contact along the grid: the limit's scan and the unresolved
        # contact's share, both at the chosen fit
        columns = self.new_contact_columns(fr, fit, self.grid)
        grid, _, _, limit = self.scan(fr, fit, columns=columns)
        kin = fit.kin
        # a misfit shape's contacts are stated for the noise it has (ContactSearchResult.
        # misfit_scale k: Σ_p k); what one more contact adds at that noise is added here / k
        k = misfit_scale(fit.chi2_shape, self._chi2_limit(fr, fit), self._dof(fr, fit))
        every = self._contacts(fit, evidence,
                               self.unresolved_covariance(fr, fit, k, columns) / k)
        found = [ct for ct in every if not ct.known]
        return ContactSearchResult(
            contacts=found, count=len(found), criterion=criterion,
            detection_limit=DetectionLimit(grid, limit, c, self.power, self.noncentrality),
            threshold=c,
            theta=fit.theta.copy(), joint_positions=kin.joints[0].copy(),
            registration=self._registration(fr, fit.reg), chi2=fit.chi2_shape, n_residuals=n_e,
            chi2_limit=self._chi2_limit(fr, fit), dof=self._dof(fr, fit), candidates=candidates,
            converged=bool(converged),
            solve_time=time.perf_counter() - t0, known=[ct for ct in every if ct.known])

    @staticmethod
    def _dof(fr: _Frame, fit: _Fit) -> int:
        """Return a fit's shape χ² degrees of freedom n_e − n_p (at least 1)."""
        return max(1, 3 * len(fr.targets) - 3 * fit.K - fr.n_reg)

    def _chi2_limit(self, fr: _Frame, fit: _Fit) -> float:
        """Return the goodness-of-fit limit of a fit's shape χ²: χ²_(n_e − n_p)(1 − α)."""
        return float(chi2_dist.ppf(1.0 - self.false_alarm, self._dof(fr, fit)))

    @staticmethod
    def _registration(fr: _Frame, reg) -> np.ndarray:
        out, i, meas = np.zeros(7), 0, fr.meas
        if meas.shape_offset_sigma > 0:
            out[:3] = reg[:3] * meas.shape_offset_sigma
            i = 3
        if meas.shape_rotation_sigma > 0:
            out[3:6] = reg[i:i + 3] * meas.shape_rotation_sigma
        if fr.shift_sigma > 0:
            out[6] = reg[-1] * fr.shift_sigma
        return out

    def detection_limit(self, meas: Measurements, arc_lengths=None, grid=None,
                        known=()) -> DetectionLimit:
        """Return the detection limit of a frame's fit without contacts found (its scan)."""
        fr = self.frame(meas, arc_lengths)
        known = self.known_contacts(known)
        self.check_known(known)
        mu = np.array([k.arc_length for k in known])
        wt = np.array([k.weight for k in known])
        fit = self.refine(fr, np.zeros((len(known), 2)), mu, np.zeros(fr.n_reg), mu=mu, wt=wt)
        g, _, _, limit = self.scan(fr, fit, grid)
        return DetectionLimit(g, limit, self.threshold, self.power, self.noncentrality)


__all__ = ['ContactPrior', 'ContactSearchEstimator', 'ContactSearchResult', 'DetectionLimit',
           'FoundContact', 'TrackedCurve']

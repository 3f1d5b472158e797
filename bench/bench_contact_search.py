"""
Measure the contact search (contacts anywhere, one frame) on frames of the Cosserat rod.

    .venv/bin/python bench/bench_contact_search.py [--frames 36] [--seed 0] [--points 41]
        [--max-contacts 2] [--segments 4] [--truth point-loads|rings] [--realism ideal|lab]
        [--json bench/results/contact_search.json] [--plot bench/results/contact_search.png]

Each frame (its own stream of the seed): the 82 mm catheter of
prb_estimator/core/model/catheter.py as the reference rod (nominal E, |μ|, magnet mass, gravity);
0, 1 or 2 contacts (the frames interleave the counts) at arc lengths uniform over the layouts
with every contact within 15–72 mm and neighbours at least 15 mm apart, each pushing on the tube
with 8–40 mN in a random direction normal to the rod's deformed tangent there (a fixed point:
the rod is solved again with the normal plane of its solution until the force stops moving);
the commanded field along a random direction mostly across the tube (axial part up to 0.3 of
the lateral) with |B| uniform in 4–12 mT, the gradient a random symmetric traceless matrix of up
to 10 /m times |B|; a tracked shape of `--points` points at equal arc-length steps with
N(0, 0.1 mm) per coordinate. The estimator gets the tracked shape, its sigma, the field and the
gradient, and the nominal model (Table 1 PRB).

A truth contact is matched to the nearest contact found within 10 mm; a frame's count is right
when nothing is found unmatched and every truth contact missed is below the estimator's own
detection limit there (the result's limit curve at the truth's arc length: such a miss is
counted as correct, and reported). The frame's number is right when the number found is that
of the truth's contacts, less any whose force is below the limit stated at its arc length (where
the contacts found are placed does not count). Errors of the matched contacts: arc length, the
lateral force error (the norm of the difference of the two 3D forces, and its two components in
the estimate's normal plane), and whether each is inside the reported ±2σ.

Search or information: each frame is fitted once more with the truth's contacts held at their
true arc lengths (their forces fitted), giving the shape χ² the truth's contacts reach in the
estimator's model. A wrong frame is the search's failure when that fit beats the estimate's by
more than the count's threshold c per contact the estimate lacks (by more than 1 where the
estimate has as many or more): a better explanation existed that the count's test would have
taken. Otherwise the estimate fits the shape as well as the truth does, or better, within what
the test can tell apart: the frame is lost to the shape's information (or, where the estimate
fits better, to the model's form error and the noise), not to the search.

The frame's information on where its contacts are: the truth's contacts refined from the truth
with their arc lengths free (the count and the starts given, nothing else; no unresolved
contact's share), whose Gauss–Newton arc sigma (linearised at the truth) says how well one
frame can place them at all: its median per contact count, beside the search's errors. And
the reference rod's own fit (`--rod-fit`, the default for point loads): the truth's model, the
count told, started at the truth, given the tracked points' true arc lengths, fitted to the
frame's shape. Its arc and force errors on the truth contacts the search matched (the table,
like for like) and over every truth contact (the JSON) are what the frame's likelihood alone
tells; the search adds its priors (the force prior, the arc range, the count's choice).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import benchlib  # noqa: E402
from prb_estimator.core.estimation.contact_search import ContactSearchEstimator  # noqa: E402
from prb_estimator.core.estimation.fused import Measurements  # noqa: E402
from prb_estimator.core.evaluation.rod_frames import GRAVITY, nominal_config  # noqa: E402
from prb_estimator.core.model import catheter  # noqa: E402
from prb_estimator.core.model.params import NAMED  # noqa: E402
from prb_estimator.core.rod import cosserat as rm  # noqa: E402

NAME = 'contact_search'
FIRST, LAST, SPACING = 0.015, 0.072, 0.015      # m: where contacts are drawn
FORCES = (8e-3, 40e-3)                          # N
FIELD = (4e-3, 12e-3)                           # T
FIELD_AXIAL, GRADIENT_MAX = 0.3, 10.0           # axial/lateral; ‖G‖_F/|B| (1/m)
SHAPE_SIGMA = 1e-4                              # m
MATCH = 0.010                                   # m
NORMAL_ITERATIONS, NORMAL_TOL = 12, 1e-9        # the follower normal's fixed point (N)
ROD_STEPS = 64


def log(text: str) -> None:
    print(text, flush=True)


def normal_plane(t: np.ndarray) -> np.ndarray:
    """Return (n_1, n_2) (3, 2) normal to the unit tangent t: the estimator's convention."""
    v = np.array([0.0, 1.0, 0.0]) - t[1] * t
    n1 = v / np.linalg.norm(v)
    return np.column_stack([n1, np.cross(t, n1)])


def rod_tangent(sol: rm.RodSolution, s: float) -> np.ndarray:
    """Return the rod's tangent d1 at arc length s (a node: load points are knots)."""
    i = int(np.argmin(np.abs(sol.s - s)))
    return sol.rotations[0, i][:, 0]


@dataclass(frozen=True)
class Catheter:
    """
    The physical catheter the truth is solved with (SI): the nominal one unless a lab is drawn.

    A flexible tube of `length` − `magnet_length` with a rigid magnet of `magnet_length` over its
    end (0: a point magnet at the tip), its dipole `direction` in the end's body frame,
    `linear_density` the tube's own weight, `field_gain` the true field and gradient at the
    magnet as a linear map of the commanded ones (8, 8) over (B, the gradient's five independent
    entries); None: as commanded.
    """

    youngs_modulus: float = catheter.YOUNGS_MODULUS
    dipole_moment: float = catheter.DIPOLE_MOMENT
    direction: tuple = (1.0, 0.0, 0.0)
    magnet_mass: float = catheter.MAGNET_MASS
    magnet_length: float = 0.0
    linear_density: float = 0.0
    field_gain: np.ndarray | None = None

    def rod(self) -> rm.Rod:
        return rm.Rod(catheter.LENGTH - self.magnet_length, self.youngs_modulus,
                      catheter.SECOND_MOMENT, poisson=catheter.POISSON,
                      linear_density=self.linear_density)

    def field(self, B, G) -> tuple[np.ndarray, np.ndarray]:
        """Return the field and gradient the magnet feels when (B, G) are commanded."""
        if self.field_gain is None:
            return np.asarray(B, float), np.asarray(G, float)
        x = self.field_gain @ np.concatenate([B, gradient_entries(G)])
        return x[:3], gradient_matrix(x[3:])


def gradient_entries(G) -> np.ndarray:
    """Return the five independent entries of a symmetric traceless gradient (3, 3)."""
    G = np.asarray(G, dtype=float)
    return np.array([G[0, 0], G[0, 1], G[0, 2], G[1, 1], G[1, 2]])


def gradient_matrix(g) -> np.ndarray:
    """Return the symmetric traceless gradient (3, 3) of its five entries."""
    a, b, c, d, e = g
    return np.array([[a, b, c], [b, d, e], [c, e, -a - d]])


def solve_truth(arcs, mags, phis, B, G, cath: Catheter = Catheter(), points: int = 41,
                guess=None):
    """
    Solve the rod under contacts pushing normal to its deformed tangent; None if unsolved.

    Contact k pushes with mags[k] (N) at phis[k] (rad) in the rod's normal plane at arcs[k] (a
    fixed point: the rod is solved again with the normal plane of its solution until the force
    stops moving). Return dict(forces (n, 3), shape (points, 3) at equal arc-length steps over
    the whole catheter, points (n, 3), solution).
    """
    arcs = np.asarray(arcs, dtype=float).reshape(-1)
    n = len(arcs)
    rod = cath.rod()
    Bt, Gt = cath.field(B, G)
    magnet = rm.TipMagnet(cath.dipole_moment, field=Bt, gradient=Gt,
                          offset=0.5 * cath.magnet_length, direction=cath.direction)
    tangents = np.tile([1.0, 0.0, 0.0], (n, 1))
    forces = np.zeros((n, 3))
    sol = None
    for _ in range(NORMAL_ITERATIONS):
        new = np.array([m * normal_plane(t) @ (math.cos(p), math.sin(p))
                        for m, p, t in zip(mags, phis, tangents)]).reshape(n, 3)
        moved = float(np.max(np.abs(new - forces), initial=0.0))
        forces = new
        if sol is not None and moved <= NORMAL_TOL:
            break
        sol = rm.solve(rod, point_loads=[rm.PointLoad(float(s), f) for s, f in zip(arcs, forces)],
                       magnet=magnet, tip_mass=cath.magnet_mass, gravity=GRAVITY,
                       steps=ROD_STEPS, initial_guess=sol if sol is not None else guess)
        if not sol.converged[0]:
            return None
        tangents = np.array([rod_tangent(sol, s) for s in arcs]).reshape(n, 3)
    # the tube along its whole length: the flexible rod, then straight through the magnet
    s = np.linspace(0.0, catheter.LENGTH, points)
    flex = rod.length
    on_rod = s <= flex
    shape = np.empty((points, 3))
    shape[on_rod] = sol.sample(s[on_rod])[0]
    shape[~on_rod] = sol.tip_position[0] + (s[~on_rod] - flex)[:, None] * sol.tip_rotation[0][:, 0]
    return dict(forces=forces, shape=shape, solution=sol,
                points=sol.sample(arcs)[0] if n else np.zeros((0, 3)))


def draw_frame(seed: int, k: int, points: int, cath: Catheter = Catheter()):
    """Return one frame: the truth's contacts, field, gradient and shapes; None if unsolved."""
    rng = np.random.default_rng([seed, k])
    n = k % 3
    slack = LAST - FIRST - (n - 1) * SPACING
    arcs = FIRST + np.sort(rng.uniform(0.0, slack, n)) + SPACING * np.arange(n) if n else \
        np.zeros(0)
    mags = rng.uniform(*FORCES, n)
    phis = rng.uniform(0.0, 2 * math.pi, n)
    psi = rng.uniform(0.0, 2 * math.pi)
    u = np.array([rng.uniform(-FIELD_AXIAL, FIELD_AXIAL), math.cos(psi), math.sin(psi)])
    u /= np.linalg.norm(u)
    A = rng.normal(size=(3, 3))
    S = 0.5 * (A + A.T)
    S -= np.trace(S) / 3.0 * np.eye(3)
    b = rng.uniform(*FIELD)
    B, G = b * u, b * rng.uniform(0.0, GRADIENT_MAX) * S / np.linalg.norm(S)
    truth = solve_truth(arcs, mags, phis, B, G, cath, points)
    if truth is None:
        return None
    shape = truth['shape']
    tracked = shape + rng.normal(0.0, SHAPE_SIGMA, shape.shape)
    return dict(index=k, arcs=arcs, forces=truth['forces'], field=B, gradient=G, shape=shape,
                tracked=tracked, points=truth['points'], magnitudes=mags, angles=phis,
                catheter=cath)


def rod_fit(frame: dict, points: int) -> dict | None:
    """
    Return the reference rod's own fit of the frame's tracked shape: what one frame tells at all.

    The truth's model (its catheter, its contacts pushing normal to the deformed tube, the
    field it feels) with the count told, started at the truth and given the tracked points'
    true arc lengths; unknown only the contacts' arc lengths (5–77.5 mm, on the flexible tube)
    and their two force components each. Least squares on the whitened points; the arc sigmas
    are its Gauss–Newton covariance at the optimum. None for a frame with no contact or a failed
    fit.
    """
    from scipy.optimize import least_squares
    n = len(frame['arcs'])
    if not n or 'magnitudes' not in frame:
        return None
    B, G, cath = frame['field'], frame['gradient'], frame['catheter']
    warm = {}

    def solved(p):
        lam = p[n:].reshape(n, 2)
        t = solve_truth(p[:n], np.linalg.norm(lam, axis=1), np.arctan2(lam[:, 1], lam[:, 0]),
                        B, G, cath, points, guess=warm.get('solution'))
        if t is not None:
            warm['solution'] = t['solution']
        return t

    def residual(p):
        t = solved(p)
        if t is None:
            raise RuntimeError('the rod did not solve')
        return ((t['shape'] - frame['tracked']) / SHAPE_SIGMA).ravel()

    lam0 = np.column_stack([frame['magnitudes'] * np.cos(frame['angles']),
                            frame['magnitudes'] * np.sin(frame['angles'])]).ravel()
    lo = np.concatenate([np.full(n, 0.005), np.full(2 * n, -0.2)])
    last = min(0.0775, cath.rod().length - 1e-3)
    hi = np.concatenate([np.full(n, last), np.full(2 * n, 0.2)])
    try:
        r = least_squares(residual, np.concatenate([frame['arcs'], lam0]), bounds=(lo, hi),
                          x_scale=0.01, diff_step=1e-4)
        cov = np.linalg.pinv(r.jac.T @ r.jac)
        t = solved(r.x)
    except (RuntimeError, ValueError, np.linalg.LinAlgError):
        return None
    if t is None:
        return None
    return dict(arcs=r.x[:n].tolist(), arc_errors=(r.x[:n] - frame['arcs']).tolist(),
                arc_sigmas=np.sqrt(np.clip(np.diag(cov)[:n], 0.0, None)).tolist(),
                force_errors=np.linalg.norm(t['forces'] - frame['forces'], axis=1).tolist(),
                chi2=float(2.0 * r.cost))


def obstacle_frame(seed: int, k: int, points: int):
    """
    Return one frame of the rod pressed against rings it is not told of (obstacles.py).

    0 or 1 contact (k even: none; odd: one), its truth solved from the obstacles alone; the
    tracked shape at `points` points with the frame's noise. None when no frame was drawn.
    """
    from prb_estimator.core.rod import obstacles
    spec = obstacles.ContactFrameSpec(shape_points=points)
    try:
        f = obstacles.contact_frame([seed, k], k % 2, 'ring', spec=spec)
    except RuntimeError:
        return None
    return dict(index=k, arcs=f.arc_lengths, forces=f.forces, field=f.field, gradient=f.gradient,
                shape=f.shape, tracked=f.tracked, points=f.points)


def lab_catheter(seed: int, k: int) -> tuple[Catheter, dict]:
    """
    Return the catheter of frame k drawn from the `lab` realism profile, and what was drawn.

    One lab per frame (prb_estimator/core/sim/realism.py, `draw_truth` from seed 1000 seed + k
    with the sim rig's default profile): Young's modulus, |μ|, the dipole's tilt, the magnet's
    mass, the rigid magnet's length, the tube's weight, and the coils' current gains. The gains
    act through the coils (config/coils.yaml, their point-dipole model at the workspace centre):
    the true field and gradient are the commanded ones plus what the gain errors of the currents
    that give them add. The estimator keeps its nominal model and is told none of it.
    """
    from prb_estimator.core.coils.model import gradient_rows, load_coil_config
    from prb_estimator.core.parameters.files import config_path
    from prb_estimator.core.sim import realism
    coils = load_coil_config(config_path('coils.yaml'))
    lab = realism.draw_truth(realism.LabProfile(), 1000 * seed + k,
                             realism.Nominal(catheter.YOUNGS_MODULUS, catheter.DIPOLE_MOMENT,
                                             catheter.MAGNET_MASS), len(coils.names), 0)
    A_B, A_G = coils.dipole_model().matrices(coils.workspace_center[None])
    rows = gradient_rows(A_G)[0][[0, 1, 2, 4, 5]]          # G_xx, G_xy, G_xz, G_yy, G_yz
    A = np.vstack([A_B[0], rows])                           # (8, n): (B, G) per ampere
    # the currents of the commanded (B, G) (least squares: six coils for eight values), off by
    # the gains; what the coils cannot give is not an error of the gains
    gain = np.eye(8) + A @ np.diag(lab.coil_gains - 1.0) @ np.linalg.pinv(A)
    cath = Catheter(youngs_modulus=lab.youngs_modulus, dipole_moment=lab.dipole_moment,
                    direction=tuple(lab.dipole_direction), magnet_mass=lab.magnet_mass,
                    magnet_length=lab.magnet_length, linear_density=lab.linear_density,
                    field_gain=gain)
    drawn = {k_: v for k_, v in lab.summary(realism.Nominal(
        catheter.YOUNGS_MODULUS, catheter.DIPOLE_MOMENT, catheter.MAGNET_MASS)).items()
        if k_ in ('youngs_modulus_rel', 'dipole_moment_rel', 'dipole_tilt_deg', 'magnet_mass_rel',
                  'magnet_length', 'linear_density', 'coil_gains')}
    drawn['field_gain_singular_values'] = np.linalg.svd(gain, compute_uv=False).tolist()
    return cath, drawn


def evaluate(frame: dict, res) -> dict:
    """Return the frame's record: matches, misses (excused or not), false alarms, errors."""
    found = list(res.contacts)
    used, matches, missed = set(), [], []
    for j, (s, F) in enumerate(zip(frame['arcs'], frame['forces'])):
        d = [abs(c.arc_length - s) if i not in used else np.inf for i, c in enumerate(found)]
        i = int(np.argmin(d)) if d else -1
        if i >= 0 and d[i] <= MATCH:
            used.add(i)
            c = found[i]
            e = c.force - F
            N = c.normal
            eN = N.T @ e
            sN = np.sqrt(np.clip(np.diag(N.T @ c.force_covariance @ N), 0.0, None))
            matches.append(dict(
                truth_index=j, arc_true=float(s), arc=c.arc_length,
                arc_error=c.arc_length - float(s), arc_sigma=c.arc_length_sigma,
                arc_inside_2sigma=bool(abs(c.arc_length - s) <= 2 * c.arc_length_sigma),
                force_true=F.tolist(), force=c.force.tolist(),
                force_error=float(np.linalg.norm(e)), lateral_error=eN.tolist(),
                lateral_sigma=sN.tolist(), force_inside_2sigma=(np.abs(eN) <= 2 * sN).tolist(),
                point_error=float(np.linalg.norm(c.point - frame['points'][j])),
                evidence=c.evidence, detection_limit=c.detection_limit))
        else:
            lim = float(res.detection_limit(s))
            missed.append(dict(arc_true=float(s), force=float(np.linalg.norm(F)), limit=lim,
                               excused=bool(np.linalg.norm(F) < lim)))
    false = [dict(arc=c.arc_length, force=float(np.linalg.norm(c.lateral)), evidence=c.evidence)
             for i, c in enumerate(found) if i not in used]
    right = not false and all(m['excused'] for m in missed)
    # by number: as many found as the truth has, less those below the limit stated there
    below = sum(float(np.linalg.norm(F)) < float(res.detection_limit(s))
                for s, F in zip(frame['arcs'], frame['forces']))
    n_true = len(frame['arcs'])
    return dict(index=frame['index'], n_true=n_true, n_found=res.count,
                right_count=bool(right),
                right_number=bool(n_true - below <= res.count <= n_true),
                matches=matches, missed=missed, false_alarms=false,
                criterion=res.criterion, candidates=res.candidates, chi2=res.chi2,
                chi2_limit=res.chi2_limit, fits=res.fits,
                n_residuals=res.n_residuals, converged=res.converged,
                seconds=res.solve_time, field_mT=1e3 * float(np.linalg.norm(frame['field'])),
                tip_deflection_mm=1e3 * float(np.linalg.norm(frame['shape'][-1, 1:])),
                limit_mN=(1e3 * res.detection_limit(LIMIT_GRID)).tolist())


LIMIT_GRID = np.arange(0.005, 0.0775, 0.0025)


def truth_arc_sigma(informed: ContactSearchEstimator, meas, arcs) -> list | None:
    """
    Return the arc sigmas (m) of the truth's contacts refined from the truth, arcs free.

    The frame's own information on where its contacts are: the Gauss–Newton covariance of the
    count's fit started at the truth (the count and the starts known, nothing else). None when
    that fit fails or the truth lies outside the search's range.
    """
    if not len(arcs):
        return []
    try:
        res = informed.estimate(meas, known=[(float(s), 1.0) for s in arcs])
    except (ValueError, RuntimeError):
        return None
    return [float(c.arc_length_sigma) for c in res.known]


def _information(rows: list) -> dict:
    """
    Return what frames `rows` tell (mm, mN; None: none).

    The median of the truth's arc sigmas; the rod's own fit's mean arc and force errors over
    every truth contact and over those the search matched, its arc sigmas' median, and the
    frames it was fitted to.
    """
    sig = [v for r in rows for v in (r.get('truth_arc_sigma') or [])]
    fits = [r['rod_fit'] for r in rows if r.get('rod_fit')]
    # like for like: the rod's errors on the truth contacts the search matched
    same = [(r['rod_fit']['arc_errors'][m['truth_index']],
             r['rod_fit']['force_errors'][m['truth_index']])
            for r in rows if r.get('rod_fit') for m in r['matches']]

    def mean(v, scale):
        return scale * float(np.mean(np.abs(v))) if len(v) else None
    return dict(truth_arc_sigma_median_mm=1e3 * float(np.median(sig)) if sig else None,
                rod_fit_frames=len(fits),
                rod_fit_arc_error_mean_mm=mean([v for f in fits for v in f['arc_errors']], 1e3),
                rod_fit_force_error_mean_mN=mean([v for f in fits for v in f['force_errors']],
                                                 1e3),
                rod_fit_arc_sigma_median_mm=(1e3 * float(np.median(
                    [v for f in fits for v in f['arc_sigmas']])) if fits else None),
                rod_fit_matched_arc_error_mean_mm=mean([a for a, _ in same], 1e3),
                rod_fit_matched_force_error_mean_mN=mean([f for _, f in same], 1e3))


def search_failure(record: dict, threshold: float) -> bool:
    """Tell whether a wrong frame's truth, held, beats its estimate by what the test takes."""
    if record['right_count'] or record.get('truth_chi2') is None:
        return False
    lacks = record['n_true'] - record['n_found']
    return record['chi2'] - record['truth_chi2'] > (threshold * lacks if lacks > 0 else 1.0)


def _matched_errors(rows: list) -> dict:
    """Return the matched contacts' mean arc error and 2σ coverage over frames `rows`."""
    m = [x for r in rows for x in r['matches']]
    fin = [v for x in m for v in x['force_inside_2sigma']]
    return dict(
        contacts_matched=len(m),
        arc_error_mean_mm=(1e3 * float(np.mean([abs(x['arc_error']) for x in m]))
                           if m else None),
        force_inside_2sigma=float(np.mean(fin)) if fin else None,
        arc_inside_2sigma=float(np.mean([x['arc_inside_2sigma'] for x in m])) if m else None)


def summarise(records: list, threshold: float) -> dict:
    """
    Return the table per true contact count and over all frames.

    `complete` / `incomplete`: the matched contacts' errors in the frames where every truth
    contact was found and nothing else, and in the frames with a miss (excused or not) or a
    false contact: a missed contact's load is taken up by the contacts found beside it.
    """
    out = {}
    for label, rows in [(str(n), [r for r in records if r['n_true'] == n]) for n in (0, 1, 2)] \
            + [('all', records)]:
        m = [x for r in rows for x in r['matches']]
        out[label] = dict(
            frames=len(rows),
            right_count=float(np.mean([r['right_count'] for r in rows])) if rows else None,
            right_number=float(np.mean([r['right_number'] for r in rows])) if rows else None,
            excused_misses=sum(x['excused'] for r in rows for x in r['missed']),
            misses=sum(not x['excused'] for r in rows for x in r['missed']),
            false_alarms=sum(len(r['false_alarms']) for r in rows),
            misfits=sum(not r['fits'] for r in rows),
            misfits_wrong=sum(not r['fits'] and not r['right_count'] for r in rows),
            search_failures=sum(search_failure(r, threshold) for r in rows),
            **_matched_errors(rows),
            force_error_mean_mN=1e3 * float(np.mean([x['force_error'] for x in m])) if m else None,
            lateral_component_error_mean_mN=(1e3 * float(np.mean(np.abs(
                [v for x in m for v in x['lateral_error']]))) if m else None),
            seconds=benchlib.stats_ms([r['seconds'] for r in rows]),
            **_information(rows),
            complete=_matched_errors([r for r in rows if not r['missed']
                                      and not r['false_alarms']]),
            incomplete=_matched_errors([r for r in rows if r['missed'] or r['false_alarms']]))
    return out


def table(summary: dict) -> str:
    """Return the summary as a markdown table."""
    def f(v, fmt):
        return '–' if v is None else format(v, fmt)
    lines = ['| contacts | frames | right number | right count | misses (excused) '
             '| false alarms | arc error mm | the truth\'s arc σ mm '
             '| force error mN | force in 2σ | arc in 2σ | median ms '
             '| the rod\'s own fit, the same contacts: arc / force error |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for k, v in summary.items():
        lines.append(
            f"| {k} | {v['frames']} "
            f"| {f(v['right_number'] and 100 * v['right_number'], '.0f')} % "
            f"| {f(v['right_count'] and 100 * v['right_count'], '.0f')} % "
            f"| {v['misses']} ({v['excused_misses']}) | {v['false_alarms']} "
            f"| {f(v['arc_error_mean_mm'], '.2f')} "
            f"| {f(v.get('truth_arc_sigma_median_mm'), '.1f')} "
            f"| {f(v['force_error_mean_mN'], '.2f')} "
            f"| {f(v['force_inside_2sigma'] and 100 * v['force_inside_2sigma'], '.0f')} % "
            f"| {f(v['arc_inside_2sigma'] and 100 * v['arc_inside_2sigma'], '.0f')} % "
            f"| {f(v['seconds']['median_ms'], '.0f')} "
            f"| {f(v.get('rod_fit_matched_arc_error_mean_mm'), '.2f')} mm / "
            f"{f(v.get('rod_fit_matched_force_error_mean_mN'), '.2f')} mN |")
    return '\n'.join(lines)


def plot(records: list, threshold: float, path: Path, note: str = '') -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    a = ax[0]
    s = 1e3 * LIMIT_GRID
    for n, colour, label in ((0, 'C0', 'no contact found'), (1, 'C1', 'beside one found')):
        curves = np.array([r['limit_mN'] for r in records if r['n_found'] == n])
        if len(curves):
            a.semilogy(s, np.median(curves, axis=0), color=colour, label=f'{label} (median)')
            a.fill_between(s, np.percentile(curves, 10, axis=0),
                           np.percentile(curves, 90, axis=0), color=colour, alpha=0.2)
    a.axhspan(1e3 * FORCES[0], 1e3 * FORCES[1], color='0.85', label='forces drawn')
    a.set_xlabel('arc length, mm')
    a.set_ylabel('detection limit, mN')
    a.set_title(f'detection limit (χ² gain {threshold:.1f}, 10–90 %)')
    a.legend(fontsize=8)
    a.grid(alpha=0.3, which='both')
    m = [(x, r['n_true']) for r in records for x in r['matches']]
    for n, mk in ((1, 'o'), (2, 's')):
        xs = [x for x, k in m if k == n]
        ax[1].errorbar([1e3 * x['arc_true'] for x in xs], [1e3 * x['arc_error'] for x in xs],
                       yerr=[2e3 * x['arc_sigma'] for x in xs], fmt=mk, ms=4, capsize=2,
                       label=f'{n} contact(s)')
        ax[2].errorbar([1e3 * np.linalg.norm(x['force_true']) for x in xs],
                       [1e3 * x['force_error'] for x in xs], fmt=mk, ms=4, label=f'{n} contact(s)')
    rod = [(s_, e, n) for r in records if r.get('rod_fit')
           for s_, e, n in zip(r['rod_fit']['arcs'], r['rod_fit']['arc_errors'],
                               [r['n_true']] * r['n_true'])]
    if rod:
        ax[1].plot([1e3 * (s_ - e) for s_, e, _ in rod], [1e3 * e for _, e, _ in rod], 'x',
                   color='0.5', ms=5, label='the rod\'s own fit, count told')
    ax[1].axhline(0, color='k', lw=0.8)
    ax[1].set_xlabel('true arc length, mm')
    ax[1].set_ylabel('arc length error ± 2σ, mm')
    ax[1].legend(fontsize=8)
    ax[1].grid(alpha=0.3)
    ax[2].set_xlabel('true force, mN')
    ax[2].set_ylabel('force error |F̂ − F|, mN')
    ax[2].legend(fontsize=8)
    ax[2].grid(alpha=0.3)
    fig.suptitle(f'Contact search on {len(records)} rod frames{note}')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--frames', type=int, default=36)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--points', type=int, default=41)
    ap.add_argument('--max-contacts', type=int, default=2)
    ap.add_argument('--prb', default='table1', choices=sorted(NAMED))
    ap.add_argument('--segments', type=int, default=None,
                    help="the chain's equal PRB segments (default: the estimator's)")
    ap.add_argument('--truth', choices=('point-loads', 'rings'), default='point-loads',
                    help='point loads on the rod (0, 1, 2 contacts), or the rod pressed against '
                         'rings it is not told of (0 or 1 contact)')
    ap.add_argument('--realism', choices=('ideal', 'lab'), default='ideal',
                    help='ideal: the truth is the nominal catheter (model-form error only); lab: '
                         'each frame\'s catheter and coil gains drawn from the lab realism '
                         'profile, unknown to the estimator (point loads only; writes '
                         f'{NAME}_lab.json/.png by default)')
    ap.add_argument('--rod-fit', action=argparse.BooleanOptionalAction, default=True,
                    help="fit each point-load frame with the reference rod itself, the count "
                         "told (what one frame tells at all; about 1 s a frame)")
    ap.add_argument('--unresolved-sigma', type=float, default=0.01,
                    help='the estimator\'s unresolved_force_sigma (N)')
    benchlib.add_json_argument(ap, NAME)
    ap.add_argument('--plot', default=None,
                    help=f'where to draw the plot (default bench/results/{NAME}.png)')
    a = ap.parse_args(argv)
    lab = a.realism == 'lab'
    if lab and a.truth != 'point-loads':
        ap.error('--realism lab draws point-load frames only')
    name = f'{NAME}_lab' if lab else NAME
    run = benchlib.Run(name, argv if argv is not None else sys.argv[1:], script=__file__)
    chain = {} if a.segments is None else dict(n_segments=a.segments)
    est = ContactSearchEstimator(nominal_config((), NAMED[a.prb]), max_contacts=a.max_contacts,
                                 unresolved_force_sigma=a.unresolved_sigma, **chain)
    held = ContactSearchEstimator(nominal_config((), NAMED[a.prb]), max_contacts=0, **chain)
    # the truth's information: its contacts refined from the truth, arc lengths free (a prior
    # of 1 m), the count known, no unresolved contact's share
    informed = ContactSearchEstimator(nominal_config((), NAMED[a.prb]), max_contacts=0,
                                      unresolved_force_sigma=0.0, **chain)
    t0 = time.perf_counter()
    records, skipped, drawn = [], [], []
    for k in range(a.frames):
        if lab:
            cath, d = lab_catheter(a.seed, k)
            drawn.append(d)
            frame = draw_frame(a.seed, k, a.points, cath)
        elif a.truth == 'point-loads':
            frame = draw_frame(a.seed, k, a.points)
        else:
            frame = obstacle_frame(a.seed, k, a.points)
        if frame is None:
            skipped.append(k)
            continue
        meas = Measurements(frame['field'], frame['gradient'], tracked_shape=frame['tracked'],
                            shape_sigma=SHAPE_SIGMA)
        res = est.estimate(meas)
        r = evaluate(frame, res)
        try:                            # the truth's contacts held at their arc lengths
            r['truth_chi2'] = held.estimate(meas, known=list(frame['arcs'])).chi2
        except (ValueError, RuntimeError):          # outside the search's range: not compared
            r['truth_chi2'] = None
        r['truth_arc_sigma'] = truth_arc_sigma(informed, meas, frame['arcs'])
        r['rod_fit'] = rod_fit(frame, a.points) if a.rod_fit else None
        records.append(r)
        log(f"frame {k}: true {r['n_true']} at {np.round(1e3 * frame['arcs'], 1).tolist()} mm "
            f"{np.round(1e3 * np.linalg.norm(frame['forces'], axis=1), 1).tolist()} mN; found "
            f"{res.count} at {np.round(1e3 * res.arc_lengths, 1).tolist()} mm "
            f"{np.round(1e3 * np.linalg.norm(res.forces, axis=1), 1).tolist()} mN; "
            f"{'right' if r['right_count'] else 'WRONG'}; χ² {res.chi2:.1f}, the truth's held "
            f"{'–' if r['truth_chi2'] is None else format(r['truth_chi2'], '.1f')}; "
            f"{1e3 * res.solve_time:.0f} ms")
    summary = summarise(records, est.threshold)
    md = table(summary)
    results = dict(
        seed=a.seed, frames=a.frames, skipped=skipped, points=a.points, prb=a.prb, truth=a.truth,
        realism=a.realism, **(dict(lab_draws=drawn) if lab else {}),
        max_contacts=a.max_contacts, threshold=est.threshold, false_alarm=est.false_alarm,
        n_segments=est.chain.n_seg, n_dof=est.chain.n_dof,
        draw=dict(first=FIRST, last=LAST, spacing=SPACING, forces=FORCES, field=FIELD,
                  field_axial=FIELD_AXIAL, gradient_max=GRADIENT_MAX, shape_sigma=SHAPE_SIGMA,
                  match=MATCH),
        summary=summary, limit_arc_lengths_mm=(1e3 * LIMIT_GRID).tolist(),
        limit_median_mN={
            str(n): np.median([r['limit_mN'] for r in records if r['n_found'] == n],
                              axis=0).tolist()
            for n in (0, 1) if any(r['n_found'] == n for r in records)},
        records=records, wall_seconds=time.perf_counter() - t0, markdown=md)
    run.write(results, a.json)
    plot_path = Path(a.plot) if a.plot else benchlib.RESULTS / f'{name}.png'
    plot(records, est.threshold, plot_path, '; lab realism (unknown to the estimator)' if lab
         else '')
    log(f'plot: {plot_path}')
    print(md)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())

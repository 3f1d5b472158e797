"""
Contacts of unknown location, live: the search of every tracked shape, tracked over time.

:class:`ContactFinder` is what estimator_node runs with `max_contacts` > 0 (through
:class:`~prb_estimator.core.estimation.modes.ContactSearchMode`) and what the offline tools
drive the same way:

- each new tracked shape (the camera's rate): one search
  (:class:`~prb_estimator.core.estimation.contact_search.ContactSearchEstimator`) warm-started
  from the live tracks' predictions, its contacts turned into detections (their covariances
  scaled by the fit's reduced χ² when the shape fails its goodness-of-fit test,
  :attr:`~prb_estimator.core.estimation.contact_search.ContactSearchResult.misfit_scale`) and
  fed to the :class:`~prb_estimator.core.estimation.contact_tracking.ContactTracker` (the
  process model: contacts persist, slide and change slowly at stated rates, and their forces
  follow the magnetic load's change between two shapes (:meth:`ContactFinder.load_change`);
  onset after `confirm_hits` frames, release after `release_misses`);
- every field (the field's rate, between shapes as well): the PRB equilibrium under that field
  with the held loads, i.e. the confirmed tracks' filtered forces at their filtered arc lengths
  and the known contacts' last forces (:meth:`ContactFinder.hold`), warm-started from the field
  before: the shape, the tip pose and the tip wrench follow the field between two shapes.

Output slots. The confirmed tracks are shown in `max_contacts` slots: a track keeps its slot from
onset to release, a new track takes the lowest free slot; a slot without a track is empty
(track id 0). A slot is `new` in the frame of its track's onset.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.estimation.config import ManipulatorConfig
from prb_estimator.core.estimation.contact_search import (ContactSearchEstimator,
                                                          ContactSearchResult)
from prb_estimator.core.estimation.contact_tracking import (ContactTracker, Detection,
                                                            FrameResult, TrackerSettings)
from prb_estimator.core.estimation.estimate import Estimate
from prb_estimator.core.estimation.fused import Measurements
from prb_estimator.core.model.loads import Loads
from prb_estimator.core.model.solvers import SolverOptions, solve

# m: the least arc-length sigma a detection carries (a contact pinned by the tube's end)
MIN_ARC_SIGMA = 1e-6


@dataclass
class Slot:
    """One output slot of the found contacts (SI, prb_base)."""

    index: int                                 # 1-based
    track_id: int = 0                          # 0: empty
    new: bool = False                          # its track's onset is this frame
    frames: int = 0                            # frames its track was detected in
    arc_length: float = 0.0                    # m
    arc_length_sigma: float = 0.0              # m
    evidence: float = 0.0                      # Δχ² of its last detection (0: coasting)
    force: np.ndarray = field(default_factory=lambda: np.zeros(3))               # N
    force_covariance: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # N²
    point: np.ndarray = field(default_factory=lambda: np.zeros(3))               # m
    # (n, 3) m: the held tube over arc length ± 2σ (the markers' band)
    band: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def empty(self) -> bool:
        return self.track_id == 0


@dataclass
class FinderUpdate:
    """What one tracked shape gave: its search, the tracker's frame and the slots after it."""

    search: ContactSearchResult
    frame: FrameResult
    slots: list
    time: float                                # s, the shape's time
    seconds: float                             # wall time of the search and the tracker


@dataclass
class ContactSearchEstimate(Estimate):
    """An estimate of the contact search mode: the held equilibrium, the slots of the finder."""

    # the known contacts' forces are `contact_forces`; the found ones are in the slots
    slots: list = field(default_factory=list)
    update: FinderUpdate | None = None         # set when this field came with a new shape
    contact_positions: np.ndarray | None = None    # (n_known, 3) where the known forces act


class ContactFinder:
    """Search each tracked shape for contacts and follow them over time (module docstring)."""

    # the search's settings at the camera's rate: refinements end at a χ² decrease of 1e-3
    # (about 0.05 σ of the unknowns), a further contact is tried only where the scan's
    # linearised gain reaches a quarter of the threshold, and its refinement given up once
    # three times the decrease still predicted cannot pass the test
    SEARCH = dict(chi2_tol=1e-3, scan_screen=0.25, early_reject=3.0)

    def __init__(self, config: ManipulatorConfig, max_contacts: int, known=(),
                 options: SolverOptions | None = None,
                 tracker: TrackerSettings | None = None, **search):
        if not 1 <= int(max_contacts) <= 8:
            raise ValueError(f'max_contacts must be 1–8, got {max_contacts}')
        search = {**self.SEARCH, **search}
        self.search = ContactSearchEstimator(config, max_contacts=int(max_contacts),
                                             options=options, **search)
        self.known = self.search.known_contacts(known)
        self.search.check_known(self.known)
        self.tracker = ContactTracker(tracker)
        self.max_contacts = int(max_contacts)
        self.slots = [Slot(i + 1) for i in range(self.max_contacts)]
        self.last: FinderUpdate | None = None
        self._known_forces = np.zeros((len(self.known), 3))
        self._known_arcs = np.array([k.arc_length for k in self.known])
        self._theta = None
        self._load = None               # (field, gradient) of the shape searched last

    def reset(self) -> None:
        """Forget every track and slot (a new session)."""
        self.tracker.reset()
        self.slots = [Slot(i + 1) for i in range(self.max_contacts)]
        self.last, self._theta, self._load = None, None, None
        self._known_forces = np.zeros((len(self.known), 3))

    def load_change(self, meas: Measurements) -> float:
        """
        Return the magnetic load's relative change since the shape searched last (0: the first).

        Called once per searched shape (:meth:`update`): it notes this shape's field and gradient
        as the last. r = (|ΔB| + L |ΔG|) / max(|B| + L |G|) of the two shapes' fields and
        gradients, L the tube's length (the gradient's field change along it): how much the loads
        that press the tube on its contacts changed (Frobenius norm of G; 0 when there is no
        field).
        """
        B = np.asarray(meas.field, dtype=float)
        G = np.asarray(meas.gradient, dtype=float)
        last, self._load = self._load, (B, G)
        if last is None:
            return 0.0
        L = float(self.search.config.rod.length)
        size = max(np.linalg.norm(B) + L * np.linalg.norm(G),
                   np.linalg.norm(last[0]) + L * np.linalg.norm(last[1]))
        if not size > 0:
            return 0.0
        return float((np.linalg.norm(B - last[0]) + L * np.linalg.norm(G - last[1])) / size)

    # -- one tracked shape --------------------------------------------------------------------
    def _starts(self) -> list:
        """Return the live tracks' (arc length, force) as the search's warm starts."""
        return [(t.arc_length, t.force) for t in self.tracker.tracks]

    def update(self, meas: Measurements, t: float, arc_lengths=None) -> FinderUpdate:
        """
        Search one tracked shape (at time `t`, s) and update the tracks and slots.

        A time before the last shape's (a replay started again) starts the tracks again.
        """
        t0 = time.perf_counter()
        if self.tracker.time is not None and t < self.tracker.time:
            self.reset()
        res = self.search.estimate(meas, arc_lengths, known=self.known, starts=self._starts())
        # a shape the model does not fit with the contacts found (its χ² test: a shape and a field
        # of different moments, or a model off the truth) tells less of them than their stated
        # covariance says: they enter the tracks with it scaled by the reduced χ²
        k = res.misfit_scale
        detections = [Detection(c.arc_length, max(c.arc_length_sigma * np.sqrt(k), MIN_ARC_SIGMA),
                                c.force, c.force_covariance * k, c.point, c.evidence)
                      for c in res.contacts]
        frame = self.tracker.update(detections, t, self.load_change(meas))
        if res.known:
            self._known_forces = np.array([k.force for k in res.known])
            self._known_arcs = np.array([k.arc_length for k in res.known])
        self._theta = res.theta.copy()
        self._assign(frame)
        self.last = FinderUpdate(res, frame, [self._copy(s) for s in self.slots], t,
                                 time.perf_counter() - t0)
        return self.last

    def _assign(self, frame: FrameResult) -> None:
        """Put the confirmed tracks in their slots (a new one in the lowest free slot)."""
        tracks = {tr.id: tr for tr in frame.tracks}
        for s in self.slots:
            if s.track_id and s.track_id not in tracks:
                self.slots[s.index - 1] = Slot(s.index)          # released
        held = {s.track_id for s in self.slots if s.track_id}
        for tr in sorted(frame.tracks, key=lambda tr: tr.arc_length):
            if tr.id in held:
                continue
            free = [s for s in self.slots if s.empty]
            if not free:                   # more tracks than slots: the rest are not shown
                break
            self.slots[free[0].index - 1] = Slot(free[0].index, tr.id)
            held.add(tr.id)
        for s in self.slots:
            if s.empty:
                continue
            tr = tracks[s.track_id]
            s.new = tr.id in frame.onsets
            s.frames = tr.seen
            s.arc_length = float(tr.arc_length)
            s.arc_length_sigma = float(tr.arc_length_sigma)
            s.evidence = float(tr.evidence) if tr.misses == 0 else 0.0
            s.force = tr.force.copy()
            s.force_covariance = tr.force_covariance
            s.point = np.zeros(3) if tr.point is None else np.asarray(tr.point, float).copy()

    @staticmethod
    def _copy(s: Slot) -> Slot:
        return Slot(s.index, s.track_id, s.new, s.frames, s.arc_length, s.arc_length_sigma,
                    s.evidence, s.force.copy(), s.force_covariance.copy(), s.point.copy(),
                    s.band.copy())

    # -- every field --------------------------------------------------------------------------
    BAND_POINTS = 9

    def _place(self, kin) -> None:
        """Put each occupied slot's point and 2σ band on the held chain `kin`."""
        lo, hi = 0.0, float(self.search.arc[-1])
        for s in self.slots:
            if s.empty:
                continue
            arcs = np.clip(s.arc_length + 2.0 * s.arc_length_sigma
                           * np.linspace(-1.0, 1.0, self.BAND_POINTS), lo, hi)
            link, off = self.search.locate(np.append(arcs, s.arc_length))
            pts = self.search.fused.chain_points(kin, link, off)
            s.band, s.point = pts[:-1], pts[-1].copy()

    def held_loads(self):
        """Return (arc lengths (K,), forces (K, 3)) the shape is held by: known, then found."""
        found = [s for s in self.slots if not s.empty]
        s = np.concatenate([self._known_arcs, [x.arc_length for x in found]])
        F = np.vstack([self._known_forces.reshape(-1, 3)]
                      + [x.force[None] for x in found]).reshape(-1, 3)
        return s, F

    def hold(self, field_, gradient, update: FinderUpdate | None = None) -> ContactSearchEstimate:
        """
        Return the equilibrium under this field with the held loads (the field-rate estimate).

        Warm-started from the field before (or the last search's fit).
        """
        t0 = time.perf_counter()
        est = self.search
        s, F = self.held_loads()
        loads = Loads(magnet=est.config.magnet(field_, gradient),
                      point_forces=est.split_forces(s, F) if len(s) else est.weight)
        x0 = None if self._theta is None else self._theta[None]
        sol = solve(est.chain, loads, x0=x0, options=est.options)
        if not sol.converged[0] and x0 is not None:
            sol = solve(est.chain, loads, options=est.options)
        ok = bool(sol.converged[0])
        kin = sol.kin
        joints = kin.joints[0]
        tip_frame = kin.tip_frame[0]
        if ok:
            self._theta = sol.theta[0].copy()
            P, R = est.fused._shape(est.config.shape_knots(joints, tip_frame))
            self._place(kin)
        else:
            P = np.full((est.config.shape_points, 3), np.nan)
            R = np.full((est.config.shape_points, 3, 3), np.nan)
        nk = len(self._known_arcs)
        points = est.contact_points(kin, self._known_arcs)[0] if nk else np.zeros((0, 3))
        return ContactSearchEstimate(
            contact_forces=self._known_forces.copy(),
            tip_position=est.config.tube_end(kin.tip[0], tip_frame),
            tip_rotation=tip_frame, joint_positions=joints, shape_points=P, shape_frames=R,
            tip_force=sol.tip_force[0], tip_moment=sol.tip_moment[0], converged=ok,
            residual=float(sol.residual[0]), iterations=int(sol.iterations),
            solve_time=time.perf_counter() - t0 + (update.seconds if update else 0.0),
            message=(f'{sum(not x.empty for x in self.slots)} contact(s) found'
                     + ('' if update is None else
                        f', search of the shape {update.seconds * 1e3:.0f} ms')),
            theta=sol.theta[0].copy(), slots=[self._copy(x) for x in self.slots], update=update,
            contact_positions=points)


__all__ = ['ContactFinder', 'ContactSearchEstimate', 'FinderUpdate', 'Slot', 'MIN_ARC_SIGMA']

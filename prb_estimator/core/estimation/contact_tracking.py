"""
Contacts over time: the contacts a frame-by-frame search finds, followed from frame to frame.

Each frame (a tracked shape at the camera's rate) gives detections: a contact's arc length and
force with their covariances, from a single-frame estimate that knows nothing of the frames
before. :class:`ContactTracker` turns them into tracks with an identity: a recursive estimate
(Kalman filter) of each contact's state x = (s, F) (arc length, m; force on the tube, N,
prb_base) under a random-walk process model (contacts persist, slide and change slowly):

    x_k = x_{k−1} + w_k,   w_k ~ N(0, Q Δt),   Q = diag(q_s², q_F² I₃)

with the stated rates q_s (m/√s) and q_F (N/√s). A contact's force follows the load that presses
the tube on it: when the magnetic load changes between two frames by a relative amount r (the
caller's `load_change`, e.g. of the field and gradient), its force may change by about r |F| at
once, so the force's process noise of that step grows by (a r |F|)² I₃ (a = `load_following`;
0: the random walk alone).

A detection is associated with a track when its arc length is within `gate` sigmas of the
track's prediction (nearest first, one detection a track); its update is the Kalman update with
the detection's covariance. A detection whose normalised innovation exceeds `reset_nis` (a
contact that jumped: pressed harder at once, or slid faster than the rate allows) restarts the
track's state from the detection, keeping its identity.

Onset and release: a detection no track takes starts a tentative track; it is confirmed (onset)
once detected in `confirm_hits` consecutive frames; a confirmed track not detected for
`release_misses` consecutive frames is released. A tentative track missed once is dropped (a
single-frame false alarm never becomes a contact). Between its detections a confirmed track
coasts on its prediction, its covariance growing with the rates.

Pure numpy: the node and the offline tools drive the same object.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

TENTATIVE, CONFIRMED, RELEASED = 'tentative', 'confirmed', 'released'


@dataclass(frozen=True)
class Detection:
    """One contact found in one frame: arc length (m) and force (N) with their covariances."""

    arc_length: float
    arc_length_sigma: float
    force: np.ndarray                          # (3,) on the tube, prb_base
    force_covariance: np.ndarray               # (3, 3) N²
    point: np.ndarray | None = None            # (3,) m, where it acts in that frame
    evidence: float = 0.0                      # its Δχ² in that frame's search


@dataclass
class TrackerSettings:
    """The process model's rates and the association and life-cycle rules (SI)."""

    arc_length_rate: float = 2e-3              # m/√s: how fast a contact may slide
    force_rate: float = 2e-3                   # N/√s: how fast its force may change
    gate: float = 3.0                          # sigmas of arc length for an association
    reset_nis: float = 25.0                    # normalised innovation (4 dof) that restarts
    confirm_hits: int = 2                      # consecutive detections for an onset
    release_misses: int = 2                    # consecutive misses for a release
    load_following: float = 1.0                # a: a force's change per relative load change

    def __post_init__(self):
        for name in ('arc_length_rate', 'force_rate', 'gate', 'reset_nis', 'load_following'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f'{name} must be finite and ≥ 0, got {v}')
        for name in ('confirm_hits', 'release_misses'):
            if int(getattr(self, name)) < 1:
                raise ValueError(f'{name} must be at least 1, got {getattr(self, name)}')


@dataclass
class Track:
    """One contact followed over frames: its state (s, F), covariance and life cycle."""

    id: int
    x: np.ndarray                              # (4,): s, Fx, Fy, Fz
    P: np.ndarray                              # (4, 4)
    status: str = TENTATIVE
    hits: int = 1                              # consecutive frames detected
    misses: int = 0                            # consecutive frames missed
    seen: int = 1                              # frames detected in all
    point: np.ndarray | None = None            # where it acted when last detected
    evidence: float = 0.0                      # Δχ² of its last detection
    onset_frame: int | None = None
    release_frame: int | None = None
    detected: bool = True                      # detected in the newest frame

    @property
    def arc_length(self) -> float:
        """Return the estimated arc length (m)."""
        return float(self.x[0])

    @property
    def arc_length_sigma(self) -> float:
        """Return the arc length's 1σ (m)."""
        return float(math.sqrt(max(self.P[0, 0], 0.0)))

    @property
    def force(self) -> np.ndarray:
        """Return the estimated force on the tube (3,), N."""
        return self.x[1:].copy()

    @property
    def force_covariance(self) -> np.ndarray:
        """Return the force's covariance (3, 3), N²."""
        return self.P[1:, 1:].copy()


@dataclass
class FrameResult:
    """What one frame changed: the confirmed tracks now, and the onsets and releases."""

    frame: int
    tracks: list = field(default_factory=list)         # confirmed, detected or coasting
    onsets: list = field(default_factory=list)         # ids confirmed in this frame
    releases: list = field(default_factory=list)       # ids released in this frame


def _measurement(d: Detection) -> tuple[np.ndarray, np.ndarray]:
    """Return (z (4,), R (4, 4)) of a detection."""
    z = np.concatenate([[float(d.arc_length)], np.asarray(d.force, dtype=float)])
    R = np.zeros((4, 4))
    R[0, 0] = float(d.arc_length_sigma) ** 2
    R[1:, 1:] = np.asarray(d.force_covariance, dtype=float)
    return z, R


def _check(d: Detection) -> None:
    z, R = _measurement(d)
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(R))):
        raise ValueError('a detection must be finite')
    if not d.arc_length_sigma > 0:
        raise ValueError(f'a detection\'s arc_length_sigma must be positive, got '
                         f'{d.arc_length_sigma}')
    if np.any(np.linalg.eigvalsh(0.5 * (R[1:, 1:] + R[1:, 1:].T)) < -1e-18):
        raise ValueError('a detection\'s force covariance must be positive semi-definite')


class ContactTracker:
    """
    Follow contacts from frame to frame (the module docstring's model and rules).

    :meth:`update` takes one frame's detections and its time (s) and returns its FrameResult;
    :attr:`tracks` holds every live track (tentative and confirmed).
    """

    def __init__(self, settings: TrackerSettings | None = None):
        self.settings = settings or TrackerSettings()
        self.tracks: list[Track] = []
        self.frame = -1
        self._time: float | None = None
        self._next_id = 1

    @property
    def time(self) -> float | None:
        """Return when (s) the last frame taken was, None before any."""
        return self._time

    def reset(self) -> None:
        """Forget every track (the identities start again at 1)."""
        self.__init__(self.settings)

    def _predict(self, dt: float, load_change: float) -> None:
        st = self.settings
        q = np.diag([st.arc_length_rate ** 2] + [st.force_rate ** 2] * 3) * dt
        follow = st.load_following * load_change
        for t in self.tracks:
            t.P = t.P + q
            if follow:                              # the force follows the load's change
                t.P[1:, 1:] += (follow * float(np.linalg.norm(t.x[1:]))) ** 2 * np.eye(3)

    def update(self, detections, time: float, load_change: float = 0.0) -> FrameResult:
        """
        Take one frame's detections (a list of :class:`Detection`) at `time` (s).

        `load_change`: the relative change (≥ 0) of the load pressing the tube since the frame
        before (the module docstring).
        """
        if not math.isfinite(time):
            raise ValueError(f'time must be finite, got {time}')
        if not (math.isfinite(load_change) and load_change >= 0):
            raise ValueError(f'load_change must be finite and ≥ 0, got {load_change}')
        if self._time is not None and time < self._time:
            raise ValueError(f'time went back: {time} after {self._time}')
        for d in detections:
            _check(d)
        st = self.settings
        dt = 0.0 if self._time is None else time - self._time
        self._time = time
        self.frame += 1
        self._predict(dt, float(load_change))
        result = FrameResult(self.frame)
        free = list(range(len(detections)))
        pairs = []
        for ti, t in enumerate(self.tracks):
            for di in free:
                d = detections[di]
                sigma = math.sqrt(t.P[0, 0] + d.arc_length_sigma ** 2)
                dist = abs(d.arc_length - t.x[0]) / sigma
                if dist <= st.gate:
                    pairs.append((dist, ti, di))
        taken_t, taken_d = set(), set()
        for dist, ti, di in sorted(pairs):          # nearest first, one detection a track
            if ti in taken_t or di in taken_d:
                continue
            taken_t.add(ti)
            taken_d.add(di)
            self._correct(self.tracks[ti], detections[di])
        for ti, t in enumerate(self.tracks):
            if ti not in taken_t:
                t.detected = False
                t.hits, t.misses = 0, t.misses + 1
        for di in range(len(detections)):
            if di not in taken_d:
                self.tracks.append(self._start(detections[di]))
        live = []
        for t in self.tracks:
            if t.status == TENTATIVE and t.detected and t.hits >= st.confirm_hits:
                t.status, t.onset_frame = CONFIRMED, self.frame
                result.onsets.append(t.id)
            if t.status == TENTATIVE and not t.detected:
                continue                            # a false alarm: dropped
            if t.status == CONFIRMED and t.misses >= st.release_misses:
                t.status, t.release_frame = RELEASED, self.frame
                result.releases.append(t.id)
                continue
            live.append(t)
        self.tracks = sorted(live, key=lambda t: t.x[0])
        result.tracks = [t for t in self.tracks if t.status == CONFIRMED]
        return result

    def _start(self, d: Detection) -> Track:
        z, R = _measurement(d)
        t = Track(self._next_id, z, R, point=None if d.point is None else np.asarray(d.point),
                  evidence=float(d.evidence))
        self._next_id += 1
        return t

    def _correct(self, t: Track, d: Detection) -> None:
        """Kalman update of `t` with `d`; restart from `d` on a jump (reset_nis)."""
        z, R = _measurement(d)
        S = t.P + R
        nu = z - t.x
        try:
            nis = float(nu @ np.linalg.solve(S, nu))
        except np.linalg.LinAlgError:
            nis = math.inf
        if nis > self.settings.reset_nis:
            t.x, t.P = z, R
        else:
            K = np.linalg.solve(S.T, t.P.T).T           # P S⁻¹ (S, P symmetric)
            t.x = t.x + K @ nu
            IK = np.eye(4) - K
            t.P = IK @ t.P @ IK.T + K @ R @ K.T         # Joseph form: stays symmetric PSD
        t.detected = True
        t.hits, t.misses, t.seen = t.hits + 1, 0, t.seen + 1
        t.point = None if d.point is None else np.asarray(d.point, dtype=float)
        t.evidence = float(d.evidence)

"""Does the published uncertainty mean what it says? From a bag: at each `experiment/frame`, the
latest contact-force estimate `prb/contact_<i>/wrench`, its covariance
`prb/contact_<i>/force_covariance` (published right after it) and the truth
`sim/contact_<i>/wrench`; the fraction of the per-axis errors (y, z: the held directions) inside
±2σ, with the errors and sigmas for plots."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from msg_adapters import magnetic as mag
from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.ros.bag.reader import BagReader
from prb_estimator.ros.bag.report import BagTopics, ReportOptions, latest_index
from prb_estimator.core.bagfile.topics import FLOAT64_ARRAY, HEADER, WRENCH_STAMPED, indexed


@dataclass
class Coverage:
    inside_2sigma: float                 # fraction of the per-axis errors within ±2σ
    n: int                               # errors counted
    errors: np.ndarray = field(repr=False, default=None)   # (samples, contacts, 2) N, estimate − truth, y and z
    sigmas: np.ndarray = field(repr=False, default=None)   # (samples, contacts, 2) N

    @property
    def mean_sigma_mN(self) -> float:
        """The mean published 1σ of the counted errors, mN (how wide the 2σ band is)."""
        if self.sigmas is None or self.errors is None:
            return float('nan')
        ok = np.isfinite(self.errors) & np.isfinite(self.sigmas)
        return 1e3 * float(self.sigmas[ok].mean()) if ok.any() else float('nan')


def force_coverage(bag_path, namespace: str = '', max_age: float = 1.0) -> Coverage:
    """Coverage of the estimator in `namespace` against the truth at the root (or the same
    namespace). BagError when the bag has no covariances or no truth."""
    with BagReader(bag_path, allow_truncated=True) as reader:
        ex = BagTopics(reader, ReportOptions(namespace=namespace))
        est = indexed('prb/contact_{i}/wrench', reader.topics, namespace)
        cov = indexed('prb/contact_{i}/force_covariance', reader.topics, namespace)
        tru = indexed('sim/contact_{i}/wrench', reader.topics, namespace) or indexed('sim/contact_{i}/wrench',
                                                                                    reader.topics, '')
        frames = ex.topic('experiment/frame', HEADER)
        contacts = sorted(set(est) & set(cov) & set(tru))
        if not contacts or frames is None:
            raise BagError(f'{bag_path}: needs prb/contact_<i>/wrench and force_covariance in {namespace or "/"}, '
                           'sim/contact_<i>/wrench and experiment/frame')
        for t in list(est.values()) + list(tru.values()):
            if reader.type_of(t) != WRENCH_STAMPED:
                raise BagError(f'{t} is not a {WRENCH_STAMPED}')
        for t in cov.values():
            if reader.type_of(t) != FLOAT64_ARRAY:
                raise BagError(f'{t} is not a {FLOAT64_ARRAY}')
        topics = [est[i] for i in contacts] + [cov[i] for i in contacts] + [tru[i] for i in contacts] + [frames]
        raw = ex.read(topics)
    t = np.asarray([lg for lg, _ in raw[frames]], dtype=np.int64)
    age = int(max_age * 1e9)
    E = np.full((len(t), len(contacts), 2), np.nan)
    S = np.full((len(t), len(contacts), 2), np.nan)
    for j, i in enumerate(contacts):
        e = ex.vectors(est[i], raw[est[i]], 'force')
        tr = ex.vectors(tru[i], raw[tru[i]], 'force')
        c_log = np.asarray([lg for lg, _ in raw[cov[i]]], dtype=np.int64)
        C = np.asarray([mag.array_to_np(m)[:9] for _, m in raw[cov[i]]], dtype=float).reshape(-1, 3, 3)
        ie, it = latest_index(e.log, t, age), latest_index(tr.log, t, age)
        for k in range(len(t)):
            if ie[k] < 0 or it[k] < 0:
                continue
            # the covariance of that estimate: the first one logged at or after the wrench
            ic = int(np.searchsorted(c_log, e.log[ie[k]], side='left'))
            if ic >= len(c_log) or c_log[ic] - e.log[ie[k]] > age:
                continue
            E[k, j] = (e.values[ie[k]] - tr.values[it[k]])[1:]
            S[k, j] = np.sqrt(np.clip(np.diagonal(C[ic])[1:], 0.0, None))
    ok = np.isfinite(E) & np.isfinite(S)
    inside = np.abs(E[ok]) <= 2 * S[ok]
    return Coverage(float(inside.mean()) if inside.size else float('nan'), int(inside.size), E, S)


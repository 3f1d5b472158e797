"""
Does the published uncertainty mean what it says? The force coverage of a bag.

At each `experiment/frame`: the latest contact-force estimate `prb/contact_<i>/wrench`, its
covariance `prb/contact_<i>/force_covariance` and the truth `sim/contact_<i>/wrench`, compared
by :func:`prb_estimator.core.evaluation.coverage.force_coverage_at`.
"""
from __future__ import annotations

import numpy as np

from msg_adapters import magnetic as mag
from prb_estimator.core.bagfile.errors import BagError
from prb_estimator.core.bagfile.topics import FLOAT64_ARRAY, HEADER, WRENCH_STAMPED, indexed
from prb_estimator.core.evaluation.coverage import Coverage, force_coverage_at
from prb_estimator.core.evaluation.report import ReportOptions
from prb_estimator.core.evaluation.sampling import LazyValues
from prb_estimator.ros.bag.extract import BagIndex, BagTopics, bag_index


def force_coverage(bag_path, namespace: str = '', max_age: float = 1.0,
                   index: BagIndex | None = None) -> Coverage:
    """
    Return the coverage of the estimator in `namespace` against the truth.

    The truth is taken from the same namespace, else the root. BagError when the bag has no
    covariances or no truth. `index`: the bag's BagIndex (default: :func:`bag_index`'s, shared
    with the reports of the same bag).
    """
    idx = index if index is not None else bag_index(bag_path)
    ex = BagTopics(idx, ReportOptions(namespace=namespace))
    est = indexed('prb/contact_{i}/wrench', idx.topics, namespace)
    cov = indexed('prb/contact_{i}/force_covariance', idx.topics, namespace)
    tru = (indexed('sim/contact_{i}/wrench', idx.topics, namespace)
           or indexed('sim/contact_{i}/wrench', idx.topics, ''))
    frames = ex.topic('experiment/frame', HEADER)
    contacts = sorted(set(est) & set(cov) & set(tru))
    if not contacts or frames is None:
        raise BagError(f'{bag_path}: needs prb/contact_<i>/wrench and force_covariance in '
                       f'{namespace or "/"}, sim/contact_<i>/wrench and experiment/frame')
    for t in list(est.values()) + list(tru.values()):
        if idx.type_of(t) != WRENCH_STAMPED:
            raise BagError(f'{t} is not a {WRENCH_STAMPED}')
    for t in cov.values():
        if idx.type_of(t) != FLOAT64_ARRAY:
            raise BagError(f'{t} is not a {FLOAT64_ARRAY}')
    t = idx.log(frames)
    estimates = [ex.vectors(est[i], 'force') for i in contacts]
    truths = [ex.vectors(tru[i], 'force') for i in contacts]
    covariances = []
    for i in contacts:
        msgs = idx.messages(cov[i])
        matrices = LazyValues(len(msgs), lambda k, m=msgs: _matrix(m.get(k)))
        covariances.append((idx.log(cov[i]), matrices))
    return force_coverage_at(t, estimates, truths, covariances, int(max_age * 1e9))


def _matrix(msg):
    """Return a force covariance message as (3, 3), None when it cannot be decoded."""
    if msg is None:
        return None
    return np.asarray(mag.array_to_np(msg)[:9], dtype=float).reshape(3, 3)

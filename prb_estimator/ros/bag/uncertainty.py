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
from prb_estimator.ros.bag.extract import BagTopics
from prb_estimator.ros.bag.reader import BagReader


def force_coverage(bag_path, namespace: str = '', max_age: float = 1.0) -> Coverage:
    """
    Return the coverage of the estimator in `namespace` against the truth.

    The truth is taken from the same namespace, else the root. BagError when the bag has no
    covariances or no truth.
    """
    with BagReader(bag_path, allow_truncated=True) as reader:
        ex = BagTopics(reader, ReportOptions(namespace=namespace))
        est = indexed('prb/contact_{i}/wrench', reader.topics, namespace)
        cov = indexed('prb/contact_{i}/force_covariance', reader.topics, namespace)
        tru = (indexed('sim/contact_{i}/wrench', reader.topics, namespace)
               or indexed('sim/contact_{i}/wrench', reader.topics, ''))
        frames = ex.topic('experiment/frame', HEADER)
        contacts = sorted(set(est) & set(cov) & set(tru))
        if not contacts or frames is None:
            raise BagError(f'{bag_path}: needs prb/contact_<i>/wrench and force_covariance in '
                           f'{namespace or "/"}, sim/contact_<i>/wrench and experiment/frame')
        for t in list(est.values()) + list(tru.values()):
            if reader.type_of(t) != WRENCH_STAMPED:
                raise BagError(f'{t} is not a {WRENCH_STAMPED}')
        for t in cov.values():
            if reader.type_of(t) != FLOAT64_ARRAY:
                raise BagError(f'{t} is not a {FLOAT64_ARRAY}')
        topics = ([est[i] for i in contacts] + [cov[i] for i in contacts]
                  + [tru[i] for i in contacts] + [frames])
        raw = ex.read(topics)
    t = np.asarray([lg for lg, _ in raw[frames]], dtype=np.int64)
    estimates = [ex.vectors(est[i], raw[est[i]], 'force') for i in contacts]
    truths = [ex.vectors(tru[i], raw[tru[i]], 'force') for i in contacts]
    covariances = []
    for i in contacts:
        c_log = np.asarray([lg for lg, _ in raw[cov[i]]], dtype=np.int64)
        C = np.asarray([mag.array_to_np(m)[:9] for _, m in raw[cov[i]]],
                       dtype=float).reshape(-1, 3, 3)
        covariances.append((c_log, C))
    return force_coverage_at(t, estimates, truths, covariances, int(max_age * 1e9))

"""
Topics of a bag as time series in prb_base, for the report, the coverage and calibration.

Vectors in `world` are taken into prb_base with the options' `base_pose`; other unknown frames
are left out (and said so in the notes).
"""
from __future__ import annotations

import numpy as np

from msg_adapters import geometry as geo, time as tm
from prb_estimator.core.bagfile.topics import WRENCH_STAMPED, detect_namespace, indexed, resolve
from prb_estimator.core.evaluation.report import ReportOptions
from prb_estimator.core.evaluation.sampling import Series
from prb_estimator.ros.bag.reader import BagReader


class BagTopics:
    """Topics of a bag as Series in prb_base; notes what was left out."""

    def __init__(self, reader: BagReader, opts: ReportOptions):
        self.reader, self.opts = reader, opts
        self.notes: list[str] = []
        self._seen: set[str] = set()
        self.ns = detect_namespace(reader.topics) if opts.namespace is None else opts.namespace
        p, R = geo.pose7_to_np(opts.base_pose)
        self.base_p, self.base_R = p, R

    def topic(self, rel: str, msgtype: str) -> str | None:
        """Return the bag topic for a relative name: in the namespace, else at the root."""
        for ns in (self.ns, ''):
            t = resolve(rel, ns)
            ty = self.reader.type_of(t)
            if ty is not None:
                if ty != msgtype:
                    self.notes.append(f'{t} has type {ty}, expected {msgtype}: not used')
                    return None
                return t
        return None

    def indexed(self, rel: str) -> dict[int, str]:
        """Return {i: topic} of the WrenchStamped topics matching `rel` with its `{i}`."""
        found = indexed(rel, self.reader.topics, self.ns) or indexed(rel, self.reader.topics, '')
        out = {}
        for i, t in found.items():
            if self.reader.type_of(t) != WRENCH_STAMPED:
                self.notes.append(f'{t} has type {self.reader.type_of(t)}, expected '
                                  f'{WRENCH_STAMPED}: not used')
            else:
                out[i] = t
        return out

    def read(self, topics: list[str]) -> dict[str, list]:
        """Return {topic: [(log_ns, message), ...]} in log order."""
        got = {t: [] for t in topics}
        for t, m, log_ns in self.reader.messages(topics, order='log'):
            got[t].append((log_ns, m))
        return got

    def _frame_ok(self, topic: str, frame: str) -> bool:
        if frame in ('prb_base', '', 'world'):
            return True
        key = f'frame:{topic}:{frame}'
        if key not in self._seen:
            self._seen.add(key)
            self.notes.append(f'{topic}: frame {frame!r} is neither prb_base nor world: those '
                              'messages are left out')
        return False

    def vectors(self, topic: str, msgs, kind: str, sign: float = 1.0, R=None) -> Series:
        """Return WrenchStamped (kind 'force') or PoseStamped (position) as prb_base vectors."""
        rows, logs, stamps = [], [], []
        for log_ns, m in msgs:
            frame = m.header.frame_id
            if kind == 'force':
                v, _ = geo.wrench_to_np(m)
                if R is not None:                      # a sensor: its own frame
                    v = sign * (R @ v)
                elif not self._frame_ok(topic, frame):
                    continue
                else:
                    v = sign * (self.base_R.T @ v if frame == 'world' else v)
            else:
                if not self._frame_ok(topic, frame):
                    continue
                v, _ = geo.pose_to_np(m.pose)
                if frame == 'world':
                    v = self.base_R.T @ (v - self.base_p)
            rows.append(v)
            logs.append(log_ns)
            stamps.append(tm.stamp_to_ns(m.header.stamp))
        return Series(topic, np.asarray(logs, dtype=np.int64), np.asarray(stamps, dtype=np.int64),
                      np.asarray(rows, dtype=float).reshape(-1, 3))

    def shapes(self, topic: str, msgs) -> Series:
        """Return Path messages as prb_base point arrays (short or non-finite paths left out)."""
        vals, logs, stamps = [], [], []
        for log_ns, m in msgs:
            frame = m.header.frame_id
            if not self._frame_ok(topic, frame):
                continue
            P, _ = geo.path_to_np(m)
            if len(P) < 2 or not np.all(np.isfinite(P)):
                continue
            if frame == 'world':
                P = (P - self.base_p) @ self.base_R
            vals.append(P)
            logs.append(log_ns)
            stamps.append(tm.stamp_to_ns(m.header.stamp))
        return Series(topic, np.asarray(logs, dtype=np.int64), np.asarray(stamps, dtype=np.int64),
                      vals)

    @staticmethod
    def stamps(topic: str, msgs, header_is_msg: bool = False) -> Series:
        """Return the header stamps of `msgs`, their frame ids as the values."""
        logs = np.asarray([lg for lg, _ in msgs], dtype=np.int64)
        hs = [m if header_is_msg else m.header for _, m in msgs]
        st = np.asarray([tm.stamp_to_ns(h.stamp) for h in hs], dtype=np.int64)
        return Series(topic, logs, st, [h.frame_id for h in hs])

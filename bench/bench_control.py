"""Tip-control timings (issue 10): the IFT tip Jacobian against a finite-difference Jacobian of
the equilibrium (the baseline), and inverse statics cold against warm-started (a moving target,
as in the controller). Medians and p99 over repeated runs, ratios in the same run.

    .venv/bin/python bench/bench_control.py
"""
from __future__ import annotations

import time

import numpy as np

from prb_estimator.control.tip import TipStatics, inverse_statics
from prb_estimator.manipulator import ManipulatorConfig
from prb_estimator.model.params import TABLE1, RodSpec

ROD = RodSpec(0.082, 300e6, 6.836e-13)
FIXTURES = [np.array([0.0299, 0.0008, -0.0010]), np.array([0.0597, 0.0015, -0.0035])]


def timed(fn, n):
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    t = np.array(t) * 1e3
    return float(np.median(t)), float(np.percentile(t, 99))


def main() -> None:
    for fixtures in (False, True):
        cfg = ManipulatorConfig(ROD, TABLE1, (0.03, 0.06) if fixtures else (), 0.176, 1.52e-3, (0.0, 0.0, -9.81))
        st = TipStatics(cfg, FIXTURES if fixtures else ())
        B = np.array([0.001, 0.004, -0.003])
        x = st.solve(B).x

        def fd():
            for k in range(3):
                for s in (1, -1):
                    e = np.zeros(3)
                    e[k] = s * 1e-6
                    st.tip(B + e, x0=x)
        jac = timed(lambda: st.jacobian(B, x0=x), 50)
        base = timed(fd, 20)
        label = 'two fixtures' if fixtures else 'free'
        print(f'[{label}] dtip/dB, IFT (one solve + one linear solve): median {jac[0]:.2f} ms, p99 {jac[1]:.2f} ms')
        print(f'[{label}] dtip/dB, central differences (6 solves):     median {base[0]:.2f} ms, p99 {base[1]:.2f} ms'
              f'  -> IFT {base[0] / jac[0]:.1f}x faster')
        targets = [st.tip(np.array([0.0, 0.003 * np.cos(a), 0.003 * np.sin(a)])) for a in np.linspace(0, 1, 30)]
        cold = timed(lambda: [inverse_statics(TipStatics(cfg, FIXTURES if fixtures else ()), t, 0.02)
                              for t in targets[:5]], 3)
        warm_st = TipStatics(cfg, FIXTURES if fixtures else ())
        state = {'B': None}

        def warm():
            for t in targets:
                r = inverse_statics(warm_st, t, 0.02, field0=state['B'])
                state['B'] = r.field
        w = timed(warm, 3)
        print(f'[{label}] inverse statics cold: median {cold[0] / 5:.1f} ms per target; warm along a path: '
              f'{w[0] / len(targets):.1f} ms per target  -> warm {cold[0] / 5 / (w[0] / len(targets)):.1f}x faster')


if __name__ == '__main__':
    main()

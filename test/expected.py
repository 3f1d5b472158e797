"""The figures the tests bound, in one place: each was measured on this 2-core machine with the
command given as its source, and a test asserts `figure.bound` = factor × measured (about 2×:
tight enough to catch a regression, loose enough for run-to-run spread). When a change moves a
figure on purpose, measure it again with the same command and update it here, with its date.
Never set one from a number the code under test printed about itself in the same run."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Figure:
    measured: float        # the worst value of the runs in `source`
    unit: str
    source: str
    factor: float = 2.0

    @property
    def bound(self) -> float:
        return self.factor * self.measured


DEMO = ('`prb demo --steps 10 --domain-id 21 --realism ideal --stall 3:1.0 --stall 6:3.5` (the options '
        'test_demo.py runs) twice, 2026-12-15 16:58, load average ~10; summary.json. Under load averages '
        'of 20–35 single samples come out paired with the wrong step (one sample off by 20+ mN): the '
        'bound catches that, a 10 mN one did not')

EXPECTED = {
    # test_demo.py: the whole pipeline against the simulated truth
    'demo_force_est_vs_truth_mae': Figure(1.87, 'mN', DEMO + ': forces.F*.est_vs_truth_mN.mae 0.42–1.87'),
    'demo_force_sensor_vs_truth_mae': Figure(0.86, 'mN', DEMO + ': forces.F*.sensor_vs_truth_mN.mae 0.39–0.86'),
    'demo_shape_truth_mae': Figure(0.037, 'mm', DEMO + ': shape_error_mm.truth.per_point_mean.mae 0.033, 0.037'),
    'demo_shape_tracker_vs_truth_mae': Figure(0.28, 'mm', DEMO + ': shape_error_mm.tracker_vs_truth 0.11, 0.28'),
    # test_bag_record_replay.py: field receipt → estimate over DDS (report of the recorded bag)
    # (12 samples on a machine shared by nine engineers' suites: 3× for the load spread)
    'bag_latency_median': Figure(13.2, 'ms', 'pytest test/test_bag_record_replay.py -k latency, 3 runs '
                                 '(2026-12-15): report(...).latency_median_ms 4.8, 13.0, 13.2 ms '
                                 '(the demo: 2.7–3.5 ms)', factor=3.0),
    # test_shape_fit.py: forces from a tracked shape (config/example_scenario.json, seeded noise)
    'shape_fit_noise_free_force': Figure(3.3e-4, 'of max |F|', 'TrackedShapeForceEstimator on the scenario shape '
                                         '(2026-12-15): max |F − F_true| / max |F_true| = 3.3e-4'),
    'shape_fit_noise_free_tip': Figure(2.9e-6, 'm', 'same run: max |tip − tip_true| = 2.9e-6 m'),
    'shape_fit_noisy_force': Figure(0.0415, 'of max |F|', 'same, 0.1 mm Gaussian noise, seed 4, 5 draws: '
                                    'mean max |F − F_true| / max |F_true| = 0.0415 (deterministic)'),
}

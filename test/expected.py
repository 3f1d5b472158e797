"""
Hold the measured figures the tests bound, each with the measurement behind it.

Each figure is the worst value of the runs of the command in its `source`, on this project's
2-core machine; a test asserts `figure.bound` = factor × measured. The factor (2 unless said)
is tight enough to catch a regression, which moves these figures by several times, and loose
enough for the spread between runs. A change that moves a figure on purpose measures it again
with the same command and updates it here. A figure is never taken from what the code under test
printed about itself in the same run.
"""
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


DEMO = (
    '`prb demo --steps 10 --realism ideal` with the stalls test_lab_demo.py adds (a stall '
    'changes which steps are marked, not the marked samples), two runs while the other test '
    'suites kept the load average near 10; the figures from summary.json. Twice the worst run '
    'stays below what one sample paired with the wrong step (20 mN or more off) adds to a mean '
    'of nine samples, so a mispaired sample fails the test'
)

EXPECTED = {
    # test_lab_demo.py: the whole pipeline against the simulated truth
    'demo_force_est_vs_truth_mae': Figure(
        1.87, 'mN', DEMO + ': forces.F*.est_vs_truth_mN.mae 0.42–1.87 (the PRB model-form error '
        'against the Cosserat rod, at tens of mN of contact force)'),
    'demo_force_sensor_vs_truth_mae': Figure(
        0.86, 'mN', DEMO + ': forces.F*.sensor_vs_truth_mN.mae 0.39–0.86 (the simulated sensors\' '
        'noise, crosstalk and tare)'),
    'demo_shape_truth_mae': Figure(
        0.037, 'mm', DEMO + ': shape_error_mm.truth.per_point_mean.mae 0.033, 0.037'),
    'demo_shape_tracker_vs_truth_mae': Figure(
        0.28, 'mm', DEMO + ': shape_error_mm.tracker_vs_truth 0.11, 0.28 (stereo triangulation '
        'of rendered, noisy images)'),
    # test_bag_record.py: field receipt → estimate over DDS (report of the recorded bag). A median
    # of 12 samples while other suites share the 2 cores: its spread between runs is scheduling,
    # not the estimate (the demo's idle graph gives 2.7–3.5 ms), so 3× the worst run
    'bag_latency_median': Figure(
        13.2, 'ms', '`pytest test/test_bag_record.py -k latency`, 3 runs: '
        'report(...).latency_median_ms 4.8, 13.0, 13.2 ms', factor=3.0),
    # test_estimation_tracked_shape.py: forces from a tracked shape (config/example_scenario.json).
    # Deterministic computations (no noise, or seeded noise): 2× covers other numpy/scipy builds
    # and BLAS orderings, far below what a wrong fit gives
    'shape_fit_noise_free_force': Figure(
        3.3e-4, 'of max |F|', 'TrackedShapeForceEstimator on the scenario\'s own shape, as '
        'test_forces_recovered_from_a_noise_free_shape computes it: max |F − F_true| / '
        'max |F_true| = 3.3e-4 (the spline resampling of the 25-point curve is the only error)'),
    'shape_fit_noise_free_tip': Figure(
        2.9e-6, 'm', 'the same computation: max |tip − tip_true| = 2.9e-6 m'),
    'shape_fit_noisy_force': Figure(
        0.0415, 'of max |F|', 'the same with 0.1 mm Gaussian noise (the tracker\'s), seed 4, 5 '
        'draws, as test_noisy_shape_gives_bounded_force_error computes it: mean '
        'max |F − F_true| / max |F_true| = 0.0415'),
}

"""
The plausibility checks of the coil, tip controller and tracker nodes' inputs, without ROS.

Each check passes what the rig makes and refuses, with a reason naming the limit, what it
cannot make; a limit of 0 is not checked; stamps use the estimator's window.
"""
import math

import numpy as np
import pytest

from prb_estimator.core import input_limits as lim
from prb_estimator.core.model import catheter

NOW = 1_800_000_000 * 10**9                  # the node's clock, ns


def test_a_command_beyond_its_limit_or_non_finite_is_refused():
    assert lim.vector_problem([0.0, 0.035, 0.0], lim.MAX_FIELD_COMMAND, 'field_command',
                              'max_field_command', 'T') is None
    why = lim.vector_problem([0.0, 0.6, 0.8], lim.MAX_FIELD_COMMAND, 'field_command',
                             'max_field_command', 'T')
    assert 'max_field_command' in why and '1 T' in why and '\n' not in why
    why = lim.vector_problem([2.0, 0.0, 0.0], lim.MAX_FORCE_COMMAND, 'force_command',
                             'max_force_command', 'N')
    assert 'max_force_command' in why
    for bad in ([math.nan, 0.0, 0.0], [0.0, math.inf, 0.0]):
        assert 'non-finite' in lim.vector_problem(bad, 0.1, 'field_command', 'x', 'T')
    assert lim.vector_problem([1e300, 0.0, 0.0], 0.0, 'field_command', 'x', 'T') is None


def test_a_point_beyond_the_tube_s_reach_is_refused():
    L, clamp = catheter.LENGTH, np.array([0.01, -0.02, 0.0])
    assert lim.reach_problem(clamp + [L, 0.0, 0.0], clamp, L, lim.MAX_TIP_EXTENT, 'tip') is None
    why = lim.reach_problem(clamp + [0.0, 0.0, 1.3 * L], clamp, L, lim.MAX_TIP_EXTENT, 'tip')
    assert 'max_extent' in why and 'cannot reach' in why
    assert 'non-finite' in lim.reach_problem([math.nan, 0, 0], clamp, L, 1.2, 'tip')
    assert lim.reach_problem([10.0, 0.0, 0.0], clamp, L, 0.0, 'tip') is None


def test_a_quaternion_must_be_a_rotation():
    assert lim.quaternion_problem([0.0, 0.0, 0.0, 1.0]) is None
    assert lim.quaternion_problem([0.0, 0.0, 0.7071068, 0.7071068]) is None
    for q in ([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 2.0], [0.5, 0.0, 0.0, 0.5]):
        assert 'not a rotation' in lim.quaternion_problem(q)
    assert 'non-finite' in lim.quaternion_problem([math.nan, 0.0, 0.0, 1.0])


def test_images_beyond_the_pixel_limit_or_another_size_than_the_camera_are_refused():
    n = lim.MAX_IMAGE_PIXELS
    assert lim.image_problem(640, 480, 640 * 3 + 16, n, (640, 480)) is None
    assert lim.image_problem(640, 480, 640 * 3, n) is None
    assert 'max_image_pixels' in lim.image_problem(4097, 4096, 4097 * 3, n)
    assert 'max_image_pixels' in lim.image_problem(100_000, 100_000, 300_000, n)
    assert 'bytes' in lim.image_problem(640, 480, 2**31, n)           # a huge row step
    assert 'camera' in lim.image_problem(320, 240, 960, n, (640, 480))
    assert lim.image_problem(100_000, 100_000, 300_000, 0) is None


@pytest.mark.parametrize('offset_s, ok', [(0.0, True), (-9.0, True), (-11.0, False),
                                          (0.5, True), (2.0, False), (-1e8, False)])
def test_stamps_are_windowed_and_a_zero_stamp_is_not_stamped(offset_s, ok):
    win = lim.stamp_window(10.0, 1.0)
    stamp = NOW + int(offset_s * 1e9)
    why = win.stamp_problem(lim.stamp_ns_or_none(stamp // 10**9, stamp % 10**9), NOW)
    assert (why is None) == ok, why
    assert win.stamp_problem(lim.stamp_ns_or_none(0, 0), NOW) is None
    assert lim.stamp_window(0.0, 0.0).stamp_problem(1, NOW) is None

"""The simulated camera's stamps under a rig solved slower than it is shown (FrameClock)."""
from prb_estimator.core.sim.frame_clock import FrameClock

MS = 1_000_000
# three sets of coil currents
A, B, C = (1.0, 0.0), (2.0, 0.5), (2.0, 0.6)


def test_a_frame_holds_the_moment_of_the_state_it_shows():
    clock = FrameClock(0)
    assert clock.frame(5 * MS) is None                  # nothing solved yet: nothing to show
    clock.solved(clock.command(A, 10 * MS))             # currents A, solved at once
    assert clock.frame(20 * MS) == 20 * MS              # at rest: the state holds now
    assert clock.frame(87 * MS) == 87 * MS
    b = clock.command(B, 100 * MS)                      # currents B arrive; the rig solves them
    # the state shown is A's, which held from 10 ms until B came: a frame of it is stamped
    # 10 ms, not newer than the last frame's, so it is not rendered
    assert clock.frame(120 * MS) is None and clock.frame(187 * MS) is None
    clock.solved(b)
    assert clock.frame(254 * MS) == 254 * MS            # B solved, nothing newer: now
    assert clock.held == 2


def test_a_state_overtaken_by_newer_currents_is_stamped_when_it_began():
    clock = FrameClock(0)
    clock.solved(clock.command(A, 10 * MS))
    assert clock.frame(20 * MS) == 20 * MS
    b = clock.command(B, 30 * MS)
    clock.command(C, 45 * MS)                           # C comes while B is being solved
    clock.solved(b)                                     # B's state now shows; C still to solve
    # B's state held from its arrival (30 ms) until C's: stamped 30 ms, the field of B's command
    assert clock.frame(60 * MS) == 30 * MS
    assert clock.frame(127 * MS) is None                # the same moment again: held
    clock.solved(45 * MS)
    assert clock.frame(194 * MS) == 194 * MS


def test_a_failed_solve_shows_the_last_state_from_then_on():
    # the node marks a failed solve solved: the last good state is what the rig shows, now
    clock = FrameClock(0)
    clock.solved(clock.command(A, 0))
    assert clock.frame(10 * MS) == 10 * MS
    failed = clock.command(B, 20 * MS)
    assert clock.frame(30 * MS) is None
    clock.solved(failed)
    assert clock.frame(40 * MS) == 40 * MS


def test_the_same_currents_again_are_no_new_state():
    # the coil node repeats its currents at the field rate: while B is solved, its repeats
    # neither start a solve nor move B's arrival, so once B is solved a frame shows it now
    clock = FrameClock(0)
    clock.solved(clock.command(A, 0))
    b = clock.command(B, 100 * MS)
    assert b == 100 * MS
    assert clock.command(B, 110 * MS) is None and clock.command(B, 120 * MS) is None
    assert clock.arrival_ns == 100 * MS
    clock.solved(b)
    assert clock.frame(130 * MS) == 130 * MS
    assert clock.command(A, 140 * MS) == 140 * MS        # back to A: a change, solved again

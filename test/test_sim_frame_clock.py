"""The simulated camera's stamps under a rig solved slower than it is shown (FrameClock)."""
from prb_estimator.core.sim.frame_clock import FrameClock

MS = 1_000_000
# four sets of coil currents
A, B, C, D = (1.0, 0.0), (2.0, 0.5), (2.0, 0.6), (0.0, 0.6)


def test_a_tick_during_a_solve_is_rendered_once_solved_with_its_own_stamp():
    clock = FrameClock(0)
    a = clock.command(A, 0)
    assert clock.frame(5 * MS) is None                  # A is being solved: the tick waits
    assert clock.solved(a)                              # solved: the waiting tick can render
    assert clock.frame(8 * MS) == 5 * MS                # stamped when it was taken
    assert clock.frame(20 * MS) == 20 * MS              # at rest: the state holds now
    assert clock.frame(87 * MS) == 87 * MS
    b = clock.command(B, 100 * MS)                      # B arrives; the rig solves it
    assert clock.frame(120 * MS) is None
    assert clock.solved(b)
    # the world at 120 ms was at B's equilibrium (B came at 100 ms): B's frame, stamped 120 ms
    assert clock.frame(125 * MS) == 120 * MS
    assert clock.frame(187 * MS) == 187 * MS
    assert (clock.held, clock.late) == (0, 2)


def test_a_solve_longer_than_a_period_keeps_the_newest_tick():
    clock = FrameClock(0)
    clock.solved(clock.command(A, 0))
    b = clock.command(B, 100 * MS)
    assert clock.frame(120 * MS) is None
    assert clock.frame(187 * MS) is None                # replaces the tick of 120 ms
    assert clock.solved(b)
    assert clock.frame(190 * MS) == 187 * MS
    assert (clock.held, clock.late) == (1, 1)


def test_a_tick_before_newer_currents_shows_the_state_it_saw():
    clock = FrameClock(0)
    clock.solved(clock.command(A, 0))
    b = clock.command(B, 30 * MS)
    assert clock.frame(40 * MS) is None                 # B's state, still being solved
    c = clock.command(C, 45 * MS)                       # C comes while B is being solved
    assert clock.solved(b)                              # the tick of 40 ms saw B, not C
    assert clock.frame(50 * MS) == 40 * MS
    assert clock.frame(107 * MS) is None                # C's state now: waits for C
    assert clock.solved(c)
    assert clock.frame(110 * MS) == 107 * MS


def test_a_tick_whose_currents_are_never_solved_has_no_frame():
    clock = FrameClock(0)
    clock.solved(clock.command(A, 0))
    b = clock.command(B, 30 * MS)
    clock.command(C, 35 * MS)
    assert clock.frame(40 * MS) is None                 # the world at 40 ms: C's state
    assert not clock.solved(b)                          # B's state is not the tick's
    d = clock.command(D, 50 * MS)
    assert not clock.solved(d)                          # C overtaken by D, never solved
    assert clock.held == 1
    assert clock.frame(107 * MS) == 107 * MS


def test_a_failed_solve_shows_the_last_state_from_then_on():
    # the node marks a failed solve solved: the last good state is what the rig shows
    clock = FrameClock(0)
    clock.solved(clock.command(A, 0))
    assert clock.frame(10 * MS) == 10 * MS
    failed = clock.command(B, 20 * MS)
    assert clock.frame(30 * MS) is None
    assert clock.solved(failed)
    assert clock.frame(32 * MS) == 30 * MS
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
    assert not clock.solved(b)                          # no tick waited
    assert clock.frame(130 * MS) == 130 * MS
    assert clock.command(A, 140 * MS) == 140 * MS       # back to A: a change, solved again

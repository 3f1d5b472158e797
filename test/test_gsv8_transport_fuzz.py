"""
Fuzz the K3D40 force path with bit flips and out-of-range values.

Fuzzing the K3D40 force path (the transport's parser + ForceProcessor, as k3d40_node runs
them) with bit flips and out-of-range values, with and without the checksum interface.

Truth: every frame carries the same bridge signals u, so every published force must be C·u.
- Out-of-range values (well-formed frames, right CRC, carrying 1e30, ±inf, NaN or a few mV/V
  beyond the amplifier's output limit on a force channel) never become a wrench, with or without
  CRC.
- With CRC, no corrupted frame becomes a wrench: none is more than 20 mN off.
- Without CRC a bit flip inside a value that stays within the input range cannot be recognised
  from the frame itself; no wrench ever comes from a value beyond the input range, and with
  ``confirm_tolerance_n`` (a frame is published only when the next one agrees with it) none is
  more than 20 mN off either while no two consecutive frames are corrupted. The same flip in two
  consecutive frames (a stuck bit) passes the confirmation: a limit of the scheme, shown as such.
"""
import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prb_estimator.core.gsv8 import protocol as gsv8
from prb_estimator.core.gsv8.force import ForceProcessor

C = np.array([[16.31, 0.42, -0.27], [-0.35, 16.74, 0.18], [0.22, -0.51, 16.05]])
CHANNELS = [1, 2, 3]
N_FRAMES = 60
TOL_N = 0.02                          # 20 mN
RANGE = 3.5
LIMIT = 1.05 * RANGE * 1.05           # ForceProcessor's plausible limit, mV/V
OUT_OF_RANGE = [1e30, -1e30, math.inf, -math.inf, math.nan, 3.9, -4.5, 1e6, 3.4e38]
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def build_stream(u, crc, channels, replaced):
    """
    `N_FRAMES` well-formed frames of u.

    `replaced` {frame: (channel index, value)} puts an out-of-range value into a frame (still well-
    formed, checksum right).
    """
    frames = []
    for k in range(N_FRAMES):
        vals = list(u) + [0.25] * (channels - 3)
        if k in replaced:
            ch, v = replaced[k]
            vals[ch] = v
        frames.append(gsv8.encode_measurement(vals, gsv8.FLOAT32, checksum=crc))
    return b''.join(frames)


CONFIRM_N = 0.005                     # confirmation tolerance in the fuzz: 5 mN


def run_path(stream, chunks, confirm=0.0):
    """Run the stream through the transport's parser and the node's ForceProcessor, in chunks."""
    parser = gsv8.StreamParser(RANGE, kinds=(gsv8.MEASUREMENT, gsv8.RESPONSE))
    proc = ForceProcessor(C, CHANNELS, input_range_mvv=RANGE, confirm_tolerance_n=confirm)
    proc.set_frame_rate(1000.0)
    out, pos, t = [], 0, 10**12
    for n in chunks:
        if pos >= len(stream):
            break
        frames = [f for f in parser.feed(stream[pos:pos + n]) if type(f) is gsv8.MeasurementFrame]
        pos += n
        t += 10**7
        out.append(proc.process(frames, t)[1])
    frames = [f for f in parser.feed(stream[pos:], final=True) if type(f) is gsv8.MeasurementFrame]
    out.append(proc.process(frames, t + 10**7)[1])
    return np.vstack(out), parser.stats, proc


def flip(stream, bits):
    b = bytearray(stream)
    for i in bits:
        b[(i // 8) % len(b)] ^= 1 << (i % 8)
    return bytes(b)


u_st = st.lists(st.floats(-3.0, 3.0, allow_nan=False, width=32), min_size=3, max_size=3)
chunks_st = st.lists(st.integers(1, 200), min_size=1, max_size=40)
channels_st = st.sampled_from([3, 8])


def replaced_st(max_size):
    return st.dictionaries(
        st.integers(0, N_FRAMES - 1),
        st.tuples(st.integers(0, 2), st.sampled_from(OUT_OF_RANGE)),
        max_size=max_size,
    )


FLIPS = given(u=u_st, channels=channels_st, chunks=chunks_st, replaced=replaced_st(6),
              bits=st.lists(st.integers(0, 8 * N_FRAMES * 36), min_size=1, max_size=25))


@pytest.mark.parametrize('crc', [True, False], ids=['crc', 'no-crc'])
@given(u=u_st, channels=channels_st, chunks=chunks_st, replaced=replaced_st(12))
@FUZZ
def test_out_of_range_values_never_become_wrenches(crc, u, channels, chunks, replaced):
    F, _, proc = run_path(build_stream(u, crc, channels, replaced), chunks)
    truth = C @ np.asarray(u, float)
    assert len(F) == N_FRAMES - len(replaced)                # every other frame is published
    assert np.abs(F - truth).max(initial=0.0) <= 1e-9 * max(1.0, np.abs(truth).max())
    assert proc.invalid == len(replaced)


@FLIPS
@FUZZ
def test_bit_flips_with_crc_give_no_wrong_wrench(u, channels, chunks, bits, replaced):
    stream = flip(build_stream(u, True, channels, replaced), bits)
    F, stats, _ = run_path(stream, chunks)
    truth = C @ np.asarray(u, float)
    err = np.abs(F - truth).max(axis=1) if len(F) else np.zeros(0)
    assert np.all(
        err <= TOL_N
    ), f'{int(np.sum(err > TOL_N))} wrong wrenches, worst {err.max():.3g} N'
    # a flip costs at most ~its frame and one more
    assert len(F) >= N_FRAMES - len(replaced) - len(bits) - 2


@FLIPS
@FUZZ
def test_bit_flips_without_crc_give_no_implausible_wrench(u, channels, chunks, bits, replaced):
    F, _, _ = run_path(flip(build_stream(u, False, channels, replaced), bits), chunks)
    # every published force comes from bridge signals within the amplifier's range
    U = np.linalg.solve(C, F.T).T if len(F) else np.zeros((0, 3))
    assert np.all(np.abs(U) <= LIMIT * (1 + 1e-9)), np.abs(U).max()


@given(
    u=u_st,
    channels=channels_st,
    chunks=chunks_st,
    replaced=replaced_st(6),
    hits=st.lists(
        st.tuples(st.integers(0, N_FRAMES // 2 - 1), st.integers(0, 8 * 38 - 1)),
        min_size=1,
        max_size=25,
    ),
)
@FUZZ
def test_bit_flips_without_crc_but_confirmed_give_no_wrong_wrench(
    u, channels, chunks, hits, replaced
):
    # flips in lone frames (every other frame at most: what confirmation is for), any number per
    # frame
    stream = build_stream(u, False, channels, replaced)
    frame_bits = 8 * (len(stream) // N_FRAMES)
    bits = [2 * slot * frame_bits + off % frame_bits for slot, off in hits]
    F, _, _ = run_path(flip(stream, bits), chunks, confirm=CONFIRM_N)
    err = np.abs(F - C @ np.asarray(u, float)).max(axis=1) if len(F) else np.zeros(0)
    assert np.all(
        err <= TOL_N
    ), f'{int(np.sum(err > TOL_N))} wrong wrenches, worst {err.max():.3g} N'


def test_a_corruption_repeated_in_the_next_frame_passes_the_confirmation():
    """
    Check the limit of confirm_tolerance_n: a flip repeated in two frames.

    The limit of confirm_tolerance_n (found by the fuzz above when it still drew flips anywhere):
    the same bit flipped in two consecutive 16-byte frames (bits 56 and 184) makes both frames
    agree, so the first is published, 12.6 N off; a checksum catches it (the CRC test above).
    """
    u = [0.0, 1.0, 0.0]
    F, _, _ = run_path(flip(build_stream(u, False, 3, {}), [56, 184]), [1], confirm=CONFIRM_N)
    err = np.abs(F - C @ np.asarray(u, float)).max(axis=1)
    assert np.sum(err > TOL_N) == 1 and 6.0 < err.max() < 25.0, err.max()
    # the same flips with CRC
    F, _, _ = run_path(flip(build_stream(u, True, 3, {}), [56, 18 * 8 + 56]), [1])
    assert np.abs(F - C @ np.asarray(u, float)).max() <= TOL_N


def campaign(crc, examples=400, seed=1, confirm=0.0):
    """Count for the report: random streams with 10 bit flips each (no value replacements)."""
    rng = np.random.default_rng(seed)
    n = dict(
        examples=examples,
        flips=0,
        frames=0,
        published=0,
        wrong=0,
        crc_errors=0,
        implausible=0,
        unconfirmed=0,
        resyncs=0,
        worst_n=0.0,
    )
    for _ in range(examples):
        u = rng.uniform(-3, 3, 3).astype(np.float32).astype(float)
        stream = build_stream(u, crc, 8, {})
        bits = rng.integers(0, 8 * len(stream), 10)
        F, stats, proc = run_path(flip(stream, bits), rng.integers(1, 200, 40), confirm)
        err = np.abs(F - C @ u).max(axis=1)
        n['flips'] += len(bits)
        n['frames'] += N_FRAMES
        n['published'] += len(F)
        n['wrong'] += int(np.sum(err > TOL_N))
        n['worst_n'] = max(n['worst_n'], float(err.max(initial=0.0)))
        n['crc_errors'] += stats.crc_errors
        n['resyncs'] += stats.resyncs
        n['implausible'] += proc.invalid
        n['unconfirmed'] += proc.unconfirmed
    return n


@pytest.mark.parametrize('crc, confirm', [(True, 0.0), (False, 0.0), (False, CONFIRM_N)],
                         ids=['crc', 'no-crc', 'no-crc-confirmed'])
def test_flip_campaign_counts(crc, confirm):
    n = campaign(crc, examples=150, confirm=confirm)
    print(
        f'\nGSV-8 fuzz campaign, {"with" if crc else "without"} CRC, confirm_tolerance_n '
        f'{confirm:g}: {n}'
    )
    if crc or confirm:
        assert n['wrong'] == 0
    if crc:
        # most flips hit a frame's CRC
        assert n['crc_errors'] > 0.5 * n['flips']
    else:
        # range-breaking flips are caught; in-range ones only by confirmation
        assert n['implausible'] > 0 and n['worst_n'] < 16.8 * 2 * LIMIT
    assert n['published'] > 0.7 * n['frames']


def test_nan_payload_bytes_are_invalid_not_crashes():
    """Send a NaN/inf bit pattern on a force channel in a frame with the right CRC."""
    body = struct.pack('>3f', 0.1, 0.2, 0.3)
    nan = bytearray(gsv8.encode_measurement([0.1, 0.2, 0.3], checksum=True))
    nan[3:7] = b'\x7f\xc0\x00\x00'
    good = bytearray(nan[:-3])
    good += gsv8.crc16_modbus(good[1:]).to_bytes(2, 'little') + b'\x85'
    F, _, proc = run_path(
        bytes(good) + gsv8.encode_measurement(list(struct.unpack('>3f', body)), checksum=True),
        [64],
    )
    assert len(F) == 1 and proc.invalid == 1

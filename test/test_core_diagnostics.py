"""
`RejectionLog`: every rejection raises the summary for its hold and names its reason.

A milder later reason never hides an earlier one; log lines are throttled per reason, not shared.
"""
from prb_estimator.core.diagnostics import ERROR, OK, WARN, RejectionLog, Status


def summary(log, now):
    st = Status('t')
    st.summary(OK, 'estimating')
    log.report(st, now)
    return st


def test_rejection_raises_the_level_for_the_hold_then_clears():
    log = RejectionLog(hold=5.0)
    log.record('bad_gradient', 'field_gradient rejected: NaN', WARN, now=10.0)
    st = summary(log, 12.0)
    assert st.level == WARN and 'field_gradient rejected: NaN' in st.message
    assert st.values['rejected.bad_gradient'] == '1' and st.values['rejected_total'] == '1'
    assert summary(log, 15.0).level == WARN                 # the hold is inclusive
    st = summary(log, 15.1)
    assert st.level == OK and st.message == 'estimating'
    assert st.values['rejected.bad_gradient'] == '1'        # the count stays


def test_a_milder_later_reason_does_not_hide_an_earlier_worse_one():
    log = RejectionLog(hold=5.0)
    log.record('bad_constraints', 'constraints rejected: fixture 1 unreachable', ERROR, now=0.0)
    log.record('waiting_for_input', 'field not used: waiting for constraints', WARN, now=0.5)
    st = summary(log, 1.0)
    assert (
        st.level == ERROR and 'fixture 1 unreachable' in st.message and 'waiting' not in st.message
    )
    # the ERROR's hold is over, the WARN's not
    st = summary(log, 5.2)
    assert st.level == WARN and 'waiting for constraints' in st.message


def test_log_lines_are_throttled_per_reason():
    log = RejectionLog(log_period=2.0)
    assert log.record('a', 'A', WARN, now=0.0) == '[a] A'
    assert log.record('a', 'A', WARN, now=0.5) is None
    assert log.record('b', 'B', WARN, now=0.6) == '[b] B'   # another reason is not swallowed
    assert log.record('a', 'A', WARN, now=1.0) is None
    assert log.record('a', 'A again', WARN, now=2.1) == '[a] A again (2 more not logged)'
    assert log.count('a') == 4 and log.total == 5


def test_reasons_are_bounded():
    log = RejectionLog(max_reasons=3)
    for k in range(10):
        log.record(f'r{k}', 'x', WARN, now=float(k))
    assert [k for k, *_ in log.active(9.0)] == ['r7', 'r8', 'r9'] and log.total == 10

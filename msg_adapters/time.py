"""builtin_interfaces/Time ↔ seconds and nanoseconds."""
from builtin_interfaces.msg import Time


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamp_to_sec(stamp: Time) -> float:
    return stamp_to_ns(stamp) * 1e-9


def ns_to_stamp(ns: int) -> Time:
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def sec_to_stamp(t: float) -> Time:
    return ns_to_stamp(round(float(t) * 1e9))

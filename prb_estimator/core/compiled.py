"""
The compiled estimate kernels' switch: numba-compiled kernels, or the pure numpy/Python path.

The live estimate's cost is the count of Python and numpy operations it touches, not its
arithmetic (a 22-unknown Newton step is microseconds of compiled code). The kernels (equilibrium
residual and Jacobian, the quasi-Newton and Gauss–Newton steps, the shape's frames, the messages'
bytes, and the reference rod's RK4 march that the simulated rig solves) are therefore also
compiled with numba, with fixed-shape float arrays in and out. The pure path stays: it is the
reference the tests check the compiled one against, and what runs where numba is not installed.

- ``PRB_ESTIMATOR_KERNELS=pure`` in the environment selects the pure path everywhere (the default,
  ``compiled``, falls back to pure when numba does not import);
- :func:`active` is read when an estimator object is built (it keeps its choice), so one process
  can hold both (the benches compare them in one run); :func:`forced` overrides it for the objects
  built inside it;
- compilation is cached on disk (numba's ``cache=True``: next to the sources, or numba's user
  cache directory when that is not writable) and happens at install (``python -m
  prb_estimator.core.compiled``, which `make venv` runs) or at a node's first start, never on a
  field: :func:`warm_up` compiles or loads every kernel and runs each once on a small case; the
  estimator node estimates only once it has returned.
"""
from __future__ import annotations

import contextlib
import os
import sys
import threading
import time

ENV = 'PRB_ESTIMATOR_KERNELS'
CHOICES = ('compiled', 'pure')

_forced: bool | None = None
_available: bool | None = None
_why_not = ''
_warm_lock = threading.Lock()
_warm_seconds: float | None = None
WARMERS: list = []        # callables that run each kernel of one module once


def wanted() -> str:
    """Return the kernels the environment asks for (ENV; 'compiled' unless it says 'pure')."""
    v = os.environ.get(ENV, 'compiled').strip().lower() or 'compiled'
    return v if v in CHOICES else 'compiled'


def available() -> bool:
    """Whether numba imports here (checked once)."""
    global _available, _why_not
    if _available is None:
        try:
            import numba  # noqa: F401
            _available = True
        except Exception as exc:           # noqa: BLE001 (any import failure: the pure path)
            _available, _why_not = False, f'numba unavailable ({type(exc).__name__}: {exc})'
    return _available


def active() -> bool:
    """Whether objects built now use the compiled kernels."""
    if _forced is not None:
        return _forced and available()
    return wanted() == 'compiled' and available()


def describe() -> str:
    """One line for diagnostics and logs: which kernels run, and why not the compiled ones."""
    if active():
        return 'compiled (numba)'
    if wanted() == 'pure' and _forced is None:
        return f'pure ({ENV}=pure)'
    if _forced is False:
        return 'pure (forced)'
    return f'pure ({_why_not or "numba unavailable"})'


@contextlib.contextmanager
def forced(enabled: bool):
    """Build objects inside with (True) or without (False) the compiled kernels."""
    global _forced
    old, _forced = _forced, bool(enabled)
    try:
        yield
    finally:
        _forced = old


def njit(fn=None, **options):
    """numba.njit with the on-disk cache and no GIL held, for the kernel modules only."""
    import numba
    opts = dict(cache=True, nogil=True, error_model='numpy')
    opts.update(options)
    return numba.njit(**opts) if fn is None else numba.njit(**opts)(fn)


def register_warmer(fn):
    """Register a function that runs one kernel module's kernels once (decorator)."""
    WARMERS.append(fn)
    return fn


def warm_up() -> float:
    """
    Compile (or load from the cache) and run every kernel once; return the seconds it took.

    A no-op returning 0 when the compiled kernels are not active. Thread-safe: a second caller
    waits for the first.
    """
    global _warm_seconds
    if not active():
        return 0.0
    with _warm_lock:
        if _warm_seconds is None:
            t0 = time.perf_counter()
            from prb_estimator.core import kernels  # noqa: F401 (registers the warmers)
            for fn in list(WARMERS):
                fn()
            _warm_seconds = time.perf_counter() - t0
        return _warm_seconds


class WarmUpFailed(RuntimeError):
    """The kernels' warm-up raised; the message is one line (:func:`failure_text`)."""


def failure_text(exc: BaseException) -> str:
    """
    Return the one line saying that the compiled kernels' warm-up raised `exc`.

    The exception's type and its first line (a numba error runs to pages), with the way out: the
    estimator node's kernels_failed reason (it then estimates nothing) and the offline tools'
    error.
    """
    lines = str(exc).strip().splitlines()
    why = f'{type(exc).__name__}: {lines[0][:300]}' if lines else type(exc).__name__
    return f'the compiled kernels failed to warm up ({why}; {ENV}=pure runs the pure path)'


def warm_up_checked() -> float:
    """
    Return :func:`warm_up`'s seconds; its failure as :class:`WarmUpFailed` (one line).

    What every offline tool calls before it times an estimate, so that no figure includes the
    kernels' compilation.
    """
    try:
        return warm_up()
    except Exception as exc:        # noqa: BLE001 (numba broken, a kernel failing to build)
        raise WarmUpFailed(failure_text(exc)) from exc


def is_warm() -> bool:
    return _warm_seconds is not None or not active()


def main(argv=None) -> int:
    """Compile every kernel into the on-disk cache (run at install)."""
    if not active():
        print(f'prb_estimator kernels: {describe()}: nothing to compile')
        return 0
    dt = warm_up()
    print(f'prb_estimator kernels: compiled and cached in {dt:.1f} s')
    return 0


if __name__ == '__main__':
    # the package's module, not this __main__ copy: the kernels register their warmers there
    from prb_estimator.core.compiled import main as _main
    sys.exit(_main())

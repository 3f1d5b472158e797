"""
The simulated rig's physics in a process of its own.

A rig's solve (the reference rod; with obstacles up to seconds) is numpy code that holds
the interpreter lock for most of its time. In the simulated lab's process it would stall whatever
else runs there for as long: the cameras' renders, the emulated amplifiers' streams, the
publishers. A lab's cameras and amplifiers do not wait for its physics, so the simulation of them
must not either. :class:`RigProcess` runs a :class:`~prb_estimator.core.sim.rig.SimRig` in a child
process (multiprocessing's spawn: a fresh interpreter that shares none of the parent's state) and
steps it over a pipe; the parent's thread waits on the pipe without holding the lock.

The child serves one request at a time: currents in, ``(Truth, warm_started)`` out (warm_started:
whether the last obstacle solve began from the previous one; None without obstacles). An error of
the step comes back as the same exception type for ValueError and RuntimeError (others as a
RuntimeError naming their type); a child that has ended raises RuntimeError on every later step.
The child ends when the parent closes it, or by itself when the parent's end of the pipe closes
(the parent ended without closing it).
"""
from __future__ import annotations

import multiprocessing
import signal
import threading

import numpy as np

from prb_estimator.core.coils.model import CoilModel
from prb_estimator.core.sim.rig import RigConfig, SimRig, Truth

ERRORS = {'ValueError': ValueError, 'RuntimeError': RuntimeError}


def _serve(conn, config: RigConfig, coils: CoilModel) -> None:
    """Run the child: build the rig, then answer each currents request with its truth."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # a terminal's Ctrl-C: the parent ends us
    try:
        rig = SimRig(config, coils)
    except Exception as exc:                          # noqa: BLE001 (reported to the parent)
        conn.send(('error', type(exc).__name__, str(exc)))
        return
    conn.send(('ready',))
    while True:
        try:
            currents = conn.recv()
        except (EOFError, OSError):                   # the parent is gone
            return
        if currents is None:
            return
        try:
            truth = rig.step(currents)
            solve = getattr(rig, 'last_obstacle_solve', None)
            conn.send(('truth', truth, None if solve is None else bool(solve.warm_started)))
        except Exception as exc:                      # noqa: BLE001 (reported to the parent)
            conn.send(('error', type(exc).__name__, str(exc)))


class RigProcess:
    """A SimRig stepped in a child process (see the module's docstring)."""

    def __init__(self, config: RigConfig, coils: CoilModel, name: str = 'sim_physics'):
        ctx = multiprocessing.get_context('spawn')
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, config, coils), name=name,
                                 daemon=True)
        self._proc.start()
        child.close()
        self._lock = threading.Lock()
        self._ready = False
        self._ended = ''            # why the child ended by itself
        self._closed = False

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def ended(self) -> str:
        """Why the child ended before it was closed ('' while it steps, or once closed)."""
        return '' if self._closed else self._ended

    def _failed(self, exc: Exception) -> RuntimeError:
        """Return the error of a pipe that failed: the child's end, or the pipe's own."""
        self._proc.join(0.5)
        if not self._proc.is_alive():
            self._ended = f'the physics process ended (exit code {self._proc.exitcode})'
        else:
            self._ended = f'the physics pipe failed: {type(exc).__name__}: {exc}'
        return RuntimeError(self._ended)

    def _receive(self):
        try:
            reply = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise self._failed(exc) from None
        if reply[0] == 'error':
            raise ERRORS.get(reply[1], RuntimeError)(
                reply[2] if reply[1] in ERRORS else f'{reply[1]}: {reply[2]}')
        return reply

    def step(self, currents) -> tuple[Truth, bool | None]:
        """Return the rig's truth for the currents, and whether its obstacle solve was warm."""
        with self._lock:
            if self._closed:
                raise RuntimeError('the physics process was closed')
            if self._ended:
                raise RuntimeError(self._ended)
            if not self._ready:
                try:
                    self._receive()
                except (ValueError, RuntimeError) as exc:
                    self._ended = self._ended or f'the physics process did not start: {exc}'
                    raise RuntimeError(self._ended) from None
                self._ready = True
            try:
                self._conn.send(np.asarray(currents, dtype=float))
            except OSError as exc:
                raise self._failed(exc) from None
            _, truth, warm = self._receive()
            return truth, warm

    def close(self, timeout: float = 2.0) -> None:
        """End the child: ask it, then terminate it if it is in a solve (idempotent)."""
        self._closed = True
        if self._proc.is_alive():
            try:
                self._conn.send(None)
            except OSError:
                pass
            self._proc.join(0.2)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout)
        self._conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

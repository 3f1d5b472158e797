"""
A small pure-Python bringup: nodes as separate processes on a loopback-only DDS.

A small pure-Python bringup (there is no ros2 launch in the wheel-based install): start nodes
as separate processes with a loopback-only DDS environment and stop them all cleanly.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml


def ros_env(domain_id: int, base: dict | None = None) -> dict:
    """Environment for an rclpy process: DDS on loopback only, its own domain (0–101)."""
    if not 0 <= int(domain_id) <= 101:
        raise ValueError(f'ROS_DOMAIN_ID must be in 0..101, got {domain_id}')
    env = dict(os.environ if base is None else base)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(int(domain_id))
    env.setdefault('PYTHONUNBUFFERED', '1')
    root = str(Path(__file__).resolve().parents[2])
    env['PYTHONPATH'] = root + (os.pathsep + env['PYTHONPATH'] if env.get('PYTHONPATH') else '')
    return env


def _lower_autogroup(pid: int, nice: int) -> None:
    """
    Give the process's scheduling autogroup the nice value `nice` (Linux, where enabled).

    Each process here starts a session of its own, and with the kernel's autogroups the CPU is
    shared between sessions first: a nice value inside one does not lower it against the others
    (/proc/<pid>/autogroup does). Nothing happens where there is no such file.
    """
    try:
        Path(f'/proc/{pid}/autogroup').write_text(str(int(nice)))
    except OSError:
        pass


class Bringup:
    """Context manager owning a set of node processes (each in its own process group)."""

    def __init__(self, domain_id: int, log_dir: str | os.PathLike | None = None):
        self.env = ros_env(domain_id)
        self._tmp = tempfile.TemporaryDirectory(prefix='prb_bringup_')
        self.log_dir = Path(log_dir) if log_dir else Path(self._tmp.name)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}
        self._stopped: set[str] = set()      # keys stop() ended (not dead() then)
        self._logs = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    def start(self, name: str, module: str, *, namespace: str | None = None,
              params: dict | None = None,
              params_file: str | os.PathLike | None = None, remaps: dict | None = None,
              extra_args: list | None = None,
              source_root: str | os.PathLike | None = None, nice: int = 0,
              env: dict | None = None, prefix: list | None = None) -> subprocess.Popen:
        """
        Run ``python -m module --ros-args ...`` as node `name`.

        `params` (a dict) is written to a params file for that node name and applied after
        `params_file`. `source_root`: a checkout of this project (e.g. a git worktree of another
        commit) to run the module from instead of this one. `nice` > 0: the process runs at that
        lower CPU priority (``nice -n``, and its session's autogroup), so that on a loaded machine
        the others come first. `env`: environment variables of this process only, set over the
        bringup's (e.g. PRB_ESTIMATOR_KERNELS). `prefix`: a command that runs the rest (e.g. a
        host of prb_estimator.lab.network: ``ip netns exec …``), which must exec it.
        """
        cmd = list(prefix or []) + (['nice', '-n', str(int(nice))] if nice else []) + \
            [sys.executable, '-m', module] + list(extra_args or []) + \
            ['--ros-args', '-r', f'__node:={name}']
        if namespace:
            cmd += ['-r', f'__ns:=/{namespace.strip("/")}']
        for src, dst in (remaps or {}).items():
            cmd += ['-r', f'{src}:={dst}']
        if params_file:
            cmd += ['--params-file', str(params_file)]
        if params:
            prefix = (namespace or '').strip('/').replace('/', '_')
            f = self.log_dir / f'{prefix}_{name}_params.yaml'
            f.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
            cmd += ['--params-file', str(f)]
        key = f'{namespace}/{name}' if namespace else name
        env, cwd = {**self.env, **{k: str(v) for k, v in (env or {}).items()}}, None
        if source_root is not None:         # `-m` looks in the working directory first
            cwd = str(Path(source_root).resolve())
            env['PYTHONPATH'] = cwd + os.pathsep + self.env['PYTHONPATH']
        proc = self._spawn(key, cmd, env, cwd)
        if nice:
            _lower_autogroup(proc.pid, nice)
        return proc

    def start_tool(self, key: str, module: str, args: list, env: dict | None = None,
                   prefix: list | None = None) -> subprocess.Popen:
        """
        Run ``python -m module args`` (a tool, e.g. ``prb bag record``) as process `key`.

        In the same environment and logged like a node (logs/<key>.log); `env` and `prefix` as
        for :meth:`start`.
        """
        return self._spawn(key, list(prefix or []) + [sys.executable, '-m', module]
                           + [str(a) for a in args],
                           {**self.env, **{k: str(v) for k, v in (env or {}).items()}}, None)

    def _spawn(self, key: str, cmd: list, env: dict, cwd) -> subprocess.Popen:
        log = open(self.log_dir / f'{key.replace("/", "_")}.log', 'wb')
        self._logs.append(log)
        proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        self.procs[key] = proc
        return proc

    def start_node(self, spec, nice: int = 0, env: dict | None = None,
                   prefix: list | None = None) -> subprocess.Popen:
        """
        Start one node of a lab graph (prb_estimator.lab.graph.NodeSpec).

        Its config file, then its parameters, its namespace and remappings; `nice`, `env` and
        `prefix` as for :meth:`start`.
        """
        where = {k: v for k, v in (('env', env), ('prefix', prefix)) if v is not None}
        return self.start(spec.name, spec.module, namespace=spec.namespace or None,
                          params=spec.params or None,
                          params_file=spec.config, remaps=spec.remaps or None, nice=nice,
                          **where)

    def log_text(self, key: str) -> str:
        p = self.log_dir / f'{key.replace("/", "_")}.log'
        return p.read_text(errors='replace') if p.exists() else ''

    def dead(self) -> dict[str, int]:
        """Return the processes that have exited unasked (not by stop()), with their codes."""
        return {k: p.returncode for k, p in self.procs.items()
                if k not in self._stopped and p.poll() is not None}

    def stop(self, timeout: float = 5.0, keys=None) -> dict[str, int]:
        """
        SIGINT every process group, then SIGTERM, then SIGKILL; returns exit codes.

        `keys`: only these processes (e.g. the publishers before the recorder), their codes.
        """
        procs = self.procs if keys is None else {k: self.procs[k] for k in keys
                                                 if k in self.procs}
        self._stopped.update(procs)
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            alive = [p for p in procs.values() if p.poll() is None]
            if not alive:
                break
            for p in alive:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for p in alive:
                try:
                    p.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        codes = {k: p.returncode for k, p in procs.items()}
        if keys is None:
            for log in self._logs:
                log.close()
            self._logs.clear()
        return codes


# Fast DDS drops a service response when the server has not yet matched the client's response
# reader (rmw_fastrtps waits 100 ms for it: "failed to send response (timeout): client will not
# receive response"); on a loaded machine discovery takes longer, so a first call can go unanswered
# although the server handled it. The conductors therefore never wait on one answer alone.
# s without an answer before a call is given up as lost: longer than any of our services takes
# (a tare, a GSV-8 connect)
ANSWER_WAIT = 5.0


def _answered(fut, seconds: float) -> bool:
    end = time.monotonic() + max(0.0, seconds)
    while not fut.done() and time.monotonic() < end:
        time.sleep(0.01)
    return fut.done()


def call_service(client, request, timeout: float = 10.0, attempt: float = ANSWER_WAIT,
                 wait=_answered):
    """
    Call an idempotent service (tare, enable, get_parameters) and return its response.

    The response of an idempotent service (tare, enable, get_parameters), the request sent again
    when no answer came within `attempt` s (a lost response, above); RuntimeError when the service
    is not there or nothing answers within `timeout` s. `wait(future, seconds)` → answered: by
    default a sleep while another thread spins the client's node; a caller that spins its node
    itself passes its own spin.
    """
    if not client.wait_for_service(timeout_sec=timeout):
        raise RuntimeError(f'service {client.srv_name} is not available')
    deadline = time.monotonic() + timeout
    while True:
        fut = client.call_async(request)
        if wait(fut, min(attempt, deadline - time.monotonic())):
            return fut.result()
        client.remove_pending_request(fut)
        if time.monotonic() >= deadline:
            raise RuntimeError(f'service {client.srv_name} did not answer within {timeout:g} s')


class LifecycleClient:
    """
    The standard lifecycle services of one managed node, as `ros2 lifecycle` uses them.

    `<node>/change_state` and `<node>/get_state`, as `ros2 lifecycle set` / `get` use them,
    on an rclpy node of the caller's, who spins it. Transitions by label: configure, activate,
    deactivate, cleanup, shutdown.
    """

    TRANSITIONS = ('configure', 'activate', 'deactivate', 'cleanup', 'shutdown')
    # the primary state each transition starts from and the one it reaches when it succeeds
    START = {'configure': 'unconfigured', 'activate': 'inactive', 'deactivate': 'active',
             'cleanup': 'inactive'}
    GOAL = {'configure': 'inactive', 'activate': 'active', 'deactivate': 'inactive',
            'cleanup': 'unconfigured', 'shutdown': 'finalized'}
    PRIMARY = ('unconfigured', 'inactive', 'active')        # shutdown starts from any of these
    TRANSITIONING = ('configuring', 'cleaningup', 'activating', 'deactivating', 'shuttingdown',
                     'errorprocessing')

    def __init__(self, node, fqn: str):
        from lifecycle_msgs.srv import ChangeState, GetState
        self.fqn = '/' + fqn.strip('/')
        self._types = ChangeState, GetState
        self._change = node.create_client(ChangeState, f'{self.fqn}/change_state')
        self._get = node.create_client(GetState, f'{self.fqn}/get_state')

    def ready(self) -> bool:
        return self._change.service_is_ready() and self._get.service_is_ready()

    def destroy(self, node) -> None:
        """Destroy the two clients on `node` (each is an entity of every wait of its executor)."""
        node.destroy_client(self._change)
        node.destroy_client(self._get)

    def change_state(self, transition: str):
        """
        Request a transition: return the Future of ChangeState.Response.

        Its `success` is False when the transition failed: the reason is in the node's log and
        /diagnostics.
        """
        if transition not in self.TRANSITIONS:
            raise ValueError(f'unknown transition {transition!r}: one of '
                             f'{", ".join(self.TRANSITIONS)}')
        req = self._types[0].Request()
        req.transition.label = transition
        return self._change.call_async(req)

    def get_state(self):
        """
        Request the state: return the Future of GetState.Response.

        Its `current_state.label` is unconfigured, inactive, active or finalized.
        """
        return self._get.call_async(self._types[1].Request())

    def forget(self, fut) -> None:
        """Drop a call given up as lost (its answer, should it come, is ignored)."""
        self._change.remove_pending_request(fut)
        self._get.remove_pending_request(fut)

    def _state(self, attempt: float, wait=_answered) -> str | None:
        st = self.get_state()
        if wait(st, attempt):
            return st.result().current_state.label
        self.forget(st)
        return None

    def _settled_state(self, deadline: float, attempt: float, wait=_answered) -> str | None:
        """Return the node's state once it answers out of a transition; None at the deadline."""
        while (left := deadline - time.monotonic()) > 0:
            label = self._state(min(attempt, left), wait)
            if label is not None and label not in self.TRANSITIONING:
                return label
        return None

    def transition(self, transition: str, timeout: float = 30.0, attempt: float = ANSWER_WAIT,
                   wait=_answered) -> None:
        """
        Carry out `transition` and return once the node has made it, also when its answer is lost.

        Then the node's state tells (the goal state: made; still the start state: the request was
        lost, sent again; a transition state: asked again). RuntimeError when the node refuses it
        or no answer comes within `timeout` s. `wait`: as for :func:`call_service`.
        """
        starts = (self.START[transition],) if transition in self.START else self.PRIMARY
        deadline = time.monotonic() + timeout
        send = True
        while time.monotonic() < deadline:
            if send:
                fut = self.change_state(transition)
                if wait(fut, min(attempt, deadline - time.monotonic())):
                    # refused: a failure, or the repeat of a request whose answer was lost and
                    # that the node made; its state tells, asked until the deadline (a loaded
                    # node answers late)
                    if fut.result().success or \
                            self._settled_state(deadline, attempt, wait) == self.GOAL[transition]:
                        return
                    raise RuntimeError(f'{self.fqn}: {transition} failed (see its log and '
                                       '/diagnostics)')
                self.forget(fut)
            label = self._state(min(attempt, deadline - time.monotonic()), wait)
            if label is None:
                send = False
                continue
            if label == self.GOAL[transition]:
                return
            if label not in starts and label not in self.TRANSITIONING:
                raise RuntimeError(f'{self.fqn}: {transition} failed: the node is {label} '
                                   '(see its log and /diagnostics)')
            send = label in starts
        raise RuntimeError(f'{self.fqn}: {transition} got no answer within {timeout:g} s')


def bring_up_managed(node, graph, timeout: float = 30.0, configured=None) -> None:
    """
    Configure, then activate, every managed driver of a lab graph (NodeSpec.managed).

    Through their lifecycle services, in graph order, with `node` spun by another thread (the
    demo's and the closed loop's conductors): every driver is configured first, then
    `configured()` runs (e.g. a wait until a recorder knows their publishers), then each is
    activated. Raises RuntimeError naming the node and the transition that failed.
    """
    clients = []
    for spec in graph:
        if not spec.managed:
            continue
        client = LifecycleClient(node, spec.key)
        deadline = time.monotonic() + timeout
        while not client.ready():
            if time.monotonic() > deadline:
                raise RuntimeError(f'{client.fqn}: lifecycle services not available within '
                                   f'{timeout:g} s')
            time.sleep(0.05)
        client.transition('configure', timeout)
        clients.append(client)
    if configured is not None:
        configured()
    for client in clients:
        client.transition('activate', timeout)
        client.destroy(node)

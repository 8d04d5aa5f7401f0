"""A policy server: one process holds the policy and serves the sample requests of many workers.

A real policy (a VLA, a diffusion policy) lives on a GPU, and a machine has fewer GPUs than
search workers. With ``run_jobs(..., policy_server=True)`` the driver starts one
:class:`PolicyServer` process; each worker's job gets a :class:`RemotePolicy` in place of the
policy its factory makes, and every ``sample`` / ``sample_batch`` / ``log_prob`` call becomes a
request to the server. The server builds each distinct policy (policy spec, env spec, env
kwargs) once, with the factory the jobs name, and keeps it; it serves whatever requests are
waiting together: the ``sample_batch`` requests with per-item streams that are waiting for one
policy, from any number of workers, become **one** ``sample_batch`` call.

Streams stay in the server: ``RemotePolicy.new_stream(seed)`` makes ``policy.new_stream(seed)``
there and hands back a handle, and ``RemotePolicy.seed(seed)`` makes the job's own stream the
same way. So a job draws exactly what the in-worker policy draws after ``seed(seed)``, however
the requests of other workers are merged with its own, for a policy whose ``sample_batch`` item
``i`` depends only on ``obs_batch[i]`` and ``streams[i]`` (the library's numpy policies, bit for
bit; a torch policy's network may round a merged batch differently in the last bits). The
policy must be a :class:`~sva_gym.protocols.BatchedPolicy` (``sample_batch`` and
``new_stream``), and, as for lockstep batches, the same object whatever global random state
its factory ran in.

    with PolicyServer() as server:
        policy = server.address.policy("examples/cartpole_policy.py:make_policy", "CartPole-v1")
        policy.seed(0)
        candidates = policy.sample(obs, 4)   # what make_policy(...) gives after seed(0)
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import threading
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sva_gym.errors import PolicyError

__all__ = ["PolicyServer", "RemotePolicy", "ServerAddress"]

_POLL = 0.05  # seconds the server waits for a request before looking for new connections


# ---------------------------------------------------------------------------------- the server


class _Served:
    """What the server holds: the policies it built and the streams it made for clients."""

    def __init__(self) -> None:
        self.policies: dict[str, Any] = {}
        self.streams: dict[int, Any] = {}
        self.next_stream = 0
        self.counts = {"calls": 0, "requests": 0, "items": 0}  # sample_batch calls, what they served

    def open(self, policy_spec: str, env_spec: str, env_kwargs: dict[str, Any],
             build_seed: int) -> tuple[str, bool, bool]:
        """The key of the policy the factory makes for this env (built on first use), and
        whether it has ``log_prob`` / ``log_prob_batch``."""
        key = json.dumps([policy_spec, env_spec, env_kwargs], sort_keys=True, default=str)
        policy = self.policies.get(key)
        if policy is None:
            from sva_gym.parallel.factories import make_env, make_policy
            from sva_gym.parallel.jobs import seed_globals

            seed_globals(build_seed)
            env = make_env(env_spec, env_kwargs)
            try:
                policy = make_policy(policy_spec, env)
            finally:
                with contextlib.suppress(Exception):
                    env.close()
            if not (callable(getattr(policy, "sample_batch", None)) and callable(getattr(policy, "new_stream", None))):
                raise PolicyError(
                    f"a policy server serves policies with sample_batch(obs_batch, n, streams) and "
                    f"new_stream(seed) (a sva_gym.protocols.BatchedPolicy); {policy_spec!r} gave a "
                    f"{type(policy).__name__}, which lacks them: run without the policy server")
            self.policies[key] = policy
        return (key, callable(getattr(policy, "log_prob", None)),
                callable(getattr(policy, "log_prob_batch", None)))

    def new_stream(self, key: str, seed: int | None) -> int:
        self.next_stream += 1
        self.streams[self.next_stream] = self.policies[key].new_stream(seed)
        return self.next_stream

    def handle(self, requests: list[tuple[Any, tuple]]) -> None:
        """Answer ``requests`` (``(connection, message)``), merging the sample requests of one
        policy into one ``sample_batch`` call."""
        merged: dict[str, list[tuple[Any, tuple]]] = {}
        for conn, msg in requests:
            if msg[0] == "sample":
                merged.setdefault(msg[1], []).append((conn, msg))
            else:
                _reply(conn, lambda msg=msg: self.answer(msg))
        for key, group in merged.items():
            try:
                outs = self.sample(key, [m for _, m in group])
            except Exception:  # noqa: BLE001 - each request again on its own, its own error
                for conn, msg in group:
                    _reply(conn, lambda msg=msg, key=key: self.sample(key, [msg])[0])
                continue
            for (conn, _), out in zip(group, outs, strict=True):
                _reply(conn, lambda out=out: out)

    def sample(self, key: str, msgs: list[tuple]) -> list[list[Any]]:
        """One ``sample_batch`` call for every item of ``msgs`` (``("sample", key, obs, ns,
        stream ids)``); per message, its items' candidates."""
        obs, ns, streams, sizes = [], [], [], []
        for _, _, o, n, ids in msgs:
            obs.extend(o)
            ns.extend(n)
            streams.extend(self.streams[i] for i in ids)
            sizes.append(len(o))
        out = list(self.policies[key].sample_batch(obs, ns, streams=streams))
        self.counts["calls"] += 1
        self.counts["requests"] += len(msgs)
        self.counts["items"] += len(obs)
        if len(out) != len(obs):
            raise PolicyError(f"{type(self.policies[key]).__name__}.sample_batch returned {len(out)} "
                              f"candidate sets for {len(obs)} observations")
        bounds = np.cumsum([0, *sizes])
        return [[np.asarray(c) for c in out[a:b]] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]

    def answer(self, msg: tuple) -> Any:
        kind = msg[0]
        if kind == "open":
            return self.open(*msg[1:])
        if kind == "new_stream":
            return self.new_stream(msg[1], msg[2])
        if kind == "stats":
            return dict(self.counts)
        if kind == "release":
            for i in msg[1]:
                self.streams.pop(i, None)
            return None
        if kind == "log_prob":
            return np.asarray(self.policies[msg[1]].log_prob(msg[2], msg[3]))
        if kind == "log_prob_batch":
            from sva_gym.protocols import log_prob_batch

            return [np.asarray(x) for x in log_prob_batch(self.policies[msg[1]], msg[2], msg[3])]
        raise ValueError(f"unknown request {kind!r}")


def _reply(conn: Any, compute: Any) -> None:
    """Send ``("ok", compute())``, or ``("error", exception)`` when it raised."""
    try:
        value = ("ok", compute())
    except Exception as exc:  # noqa: BLE001 - the client raises it
        value = ("error", exc, "".join(traceback.format_exception(exc)))
    try:
        conn.send(value)
    except (OSError, EOFError):
        pass  # the worker is gone
    except Exception as exc:  # noqa: BLE001 - an exception or a result that does not pickle
        with contextlib.suppress(OSError, EOFError):
            conn.send(("error", PolicyError(f"the policy server could not send its answer: "
                                            f"{type(exc).__name__}: {exc}"), ""))


def _serve(address: str, authkey: bytes, ready: Any = None) -> None:
    """The server process: accept workers, answer their requests, stop when the driver is gone.

    ``ready`` (an event) is set once the socket listens: its file exists from ``bind``, a
    moment before ``listen``, and a client connecting in between is refused."""
    import multiprocessing as mp
    import signal
    from multiprocessing.connection import Listener, wait

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle
    parent = mp.parent_process()
    listener = Listener(address, family="AF_UNIX", authkey=authkey)
    if ready is not None:
        ready.set()
    conns: list[Any] = []
    lock = threading.Lock()

    def accept() -> None:
        while True:
            try:
                c = listener.accept()
            except OSError:
                return
            except Exception:  # noqa: BLE001 - a client that failed the handshake
                continue
            with lock:
                conns.append(c)

    threading.Thread(target=accept, daemon=True, name="sva-policy-server-accept").start()
    served = _Served()
    while parent is None or parent.is_alive():
        with lock:
            live = list(conns)
        if not live:
            time.sleep(_POLL)
            continue
        requests = []
        for c in wait(live, timeout=_POLL):
            try:
                msg = c.recv()
            except (OSError, EOFError):
                with lock:
                    conns.remove(c)
                continue
            if msg[0] == "shutdown":
                return
            requests.append((c, msg))
        if requests:
            served.handle(requests)


class PolicyServer:
    """The server process (started here) and its :class:`ServerAddress`; :meth:`close` stops it.

    Args:
        mp_context: the multiprocessing start method of the server process (``"spawn"``: a
            fresh interpreter, which suits a GPU policy).
    """

    def __init__(self, mp_context: str = "spawn"):
        import multiprocessing as mp

        self._dir = tempfile.mkdtemp(prefix="sva-policy-")  # short: a Unix socket path is limited
        self.address = ServerAddress(os.path.join(self._dir, "socket"), os.urandom(16))
        ctx = mp.get_context(mp_context)
        ready = ctx.Event()
        self._process = ctx.Process(
            target=_serve, args=(self.address.path, self.address.authkey, ready), daemon=True,
            name="sva-policy-server")
        self._process.start()
        t0 = time.monotonic()
        while not ready.wait(0.01):  # the socket listens (its file alone is not enough)
            if not self._process.is_alive():
                raise RuntimeError(f"the policy server exited at start (exit code {self._process.exitcode})")
            if time.monotonic() - t0 > 120:
                self.close()
                raise RuntimeError("the policy server did not start within 120 s")

    def stats(self) -> dict[str, int]:
        """``calls``: the policy's ``sample_batch`` calls so far; ``requests`` and ``items``:
        the workers' requests and the observations they served (``requests > calls``: requests
        of several workers were merged)."""
        return _call(self.address.connection(), "stats")

    def close(self) -> None:
        """Stop the server process and remove its socket."""
        from multiprocessing.connection import Client

        if self._process.is_alive():
            with contextlib.suppress(Exception):
                conn = Client(self.address.path, family="AF_UNIX", authkey=self.address.authkey)
                conn.send(("shutdown",))
                conn.close()
            self._process.join(timeout=5)
            if self._process.is_alive():
                self._process.kill()
                self._process.join(timeout=5)
        pid, conn = _CONNECTIONS.pop(self.address.path, (None, None))
        if conn is not None and pid == os.getpid():
            with contextlib.suppress(OSError):
                conn.close()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> PolicyServer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ---------------------------------------------------------------------------------- the client


_CONNECTIONS: dict[str, tuple[int, Any]] = {}  # per server: (this process's id, its connection)


@dataclass(frozen=True)
class ServerAddress:
    """Where a worker reaches the policy server (picklable: it travels with the jobs)."""

    path: str
    authkey: bytes

    def connection(self) -> Any:
        """This process's connection to the server (made on first use)."""
        pid, conn = _CONNECTIONS.get(self.path, (None, None))
        if conn is None or conn.closed or pid != os.getpid():  # a forked child makes its own
            from multiprocessing.connection import Client

            _forget_stopped_servers()
            conn = Client(self.path, family="AF_UNIX", authkey=self.authkey)
            _CONNECTIONS[self.path] = (os.getpid(), conn)
        return conn

    def policy(self, policy_spec: str, env_spec: str, env_kwargs: dict[str, Any] | None = None, *,
               build_seed: int = 0) -> RemotePolicy:
        """The server's policy for ``policy_spec`` and this env (built there on first use, after
        seeding the global generators with ``build_seed`` as a job does), as a
        :class:`RemotePolicy` with ``log_prob`` (and ``log_prob_batch``) where the served
        policy has them.

        Raises:
            PolicyError: the factory failed, or its policy is not a ``BatchedPolicy``.
        """
        conn = self.connection()
        key, has_lp, has_lpb = _call(conn, "open", policy_spec, env_spec, dict(env_kwargs or {}),
                                     int(build_seed))
        cls = RemotePolicy
        if has_lp:
            cls = _RemoteLogProbBatchPolicy if has_lpb else _RemoteLogProbPolicy
        return cls(conn, key, policy_spec)


def _forget_stopped_servers() -> None:
    """Close this process's connections to servers that have stopped (their socket is gone): a
    long-lived worker (a reused Ray worker) serves one run after another."""
    for path, (pid, conn) in list(_CONNECTIONS.items()):
        if not os.path.exists(path):
            del _CONNECTIONS[path]
            if pid == os.getpid():
                with contextlib.suppress(OSError):
                    conn.close()


def _call(conn: Any, *msg: Any) -> Any:
    conn.send(msg)
    reply = conn.recv()
    if reply[0] == "error":
        raise reply[1]
    return reply[1]


class _Stream:
    """A handle on a stream that lives in the server."""

    __slots__ = ("id",)

    def __init__(self, i: int):
        self.id = i


class RemotePolicy:
    """A policy held by a :class:`PolicyServer`, called from a worker (made by
    :meth:`ServerAddress.policy`): ``sample``,
    ``sample_batch``, ``new_stream``, ``seed``, and ``log_prob`` / ``log_prob_batch`` where the
    served policy has them (:class:`~sva_gym.protocols.BatchedPolicy`). :meth:`close` frees the
    streams it made in the server."""

    def __init__(self, conn: Any, key: str, name: str):
        self._conn, self._key, self.name = conn, key, name
        self._own: _Stream | None = None
        self._made: list[int] = []

    def new_stream(self, seed: int | None) -> _Stream:
        """A stream in the server: the one ``seed(seed)`` gives the served policy."""
        s = _Stream(_call(self._conn, "new_stream", self._key, None if seed is None else int(seed)))
        self._made.append(s.id)
        return s

    def seed(self, seed: int | None) -> None:
        """This policy's own stream becomes ``new_stream(seed)``."""
        old, self._own = self._own, self.new_stream(seed)
        if old is not None:
            self._release([old.id])

    def _own_stream(self) -> _Stream:
        if self._own is None:
            self._own = self.new_stream(None)
        return self._own

    def sample(self, obs: Any, n: int) -> np.ndarray:
        """``n`` candidates at ``obs`` from this policy's own stream."""
        return _call(self._conn, "sample", self._key, [obs], [int(n)], [self._own_stream().id])[0]

    def sample_batch(self, obs_batch: Sequence[Any], n: int | Sequence[int],
                     streams: Sequence[Any] | None = None) -> Any:
        """:class:`~sva_gym.protocols.BatchedPolicy`'s ``sample_batch``, served in the server
        (without ``streams``: item by item from this policy's own stream, in order)."""
        obs_batch = list(obs_batch)
        whole = isinstance(n, int | np.integer)
        ns = [int(n)] * len(obs_batch) if whole else [int(k) for k in n]
        if len(ns) != len(obs_batch) or (streams is not None and len(streams) != len(obs_batch)):
            raise ValueError(f"sample_batch needs one count and one stream per observation, got "
                             f"{len(obs_batch)} observations, {len(ns)} counts"
                             + ("" if streams is None else f", {len(streams)} streams"))
        if streams is None:
            out = [self.sample(o, k) for o, k in zip(obs_batch, ns, strict=True)]
        else:
            out = _call(self._conn, "sample", self._key, obs_batch, ns, [s.id for s in streams])
        return np.stack(out) if whole else out

    def _release(self, ids: list[int]) -> None:
        with contextlib.suppress(OSError, EOFError):
            _call(self._conn, "release", ids)
        self._made = [i for i in self._made if i not in ids]

    def close(self) -> None:
        """Free every stream this policy made in the server."""
        if self._made:
            self._release(list(self._made))
        self._own = None

    def __repr__(self) -> str:
        return f"RemotePolicy({self.name!r})"


class _RemoteLogProbPolicy(RemotePolicy):
    def log_prob(self, obs: Any, candidates: np.ndarray) -> np.ndarray:
        """The served policy's ``log_prob``."""
        return _call(self._conn, "log_prob", self._key, obs, np.asarray(candidates))


class _RemoteLogProbBatchPolicy(_RemoteLogProbPolicy):
    def log_prob_batch(self, obs_batch: Sequence[Any], candidates: Sequence[Any]) -> list[np.ndarray]:
        """The served policy's ``log_prob_batch``."""
        return _call(self._conn, "log_prob_batch", self._key, list(obs_batch), [np.asarray(c) for c in candidates])

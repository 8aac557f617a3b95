"""Where a sweep's runs execute: worker processes on this machine, or Ray tasks.

Both backends call a module-level task function ``fn(job, *args)`` and yield its
results as they finish (in completion order; the table sorts them by index). The job
(scenario dict and shared options) crosses to each worker once: as the worker's
initializer argument for the local pool, as one object in Ray's store for Ray. Ray is
imported only when the Ray backend is entered, so ``import coopsim.sweep`` never needs it.

On an interruption (Ctrl-C or SIGTERM in the driver, or the consumer stopping early) the
runs not yet started are cancelled and the runs in progress are dropped: local workers
ignore SIGINT and SIGTERM (the driver handles both) and are killed, Ray tasks are
cancelled. A local worker that dies (killed, out of memory) ends the sweep with one
message; the rows already written are kept for ``--resume``.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from coopsim.errors import ConfigError

BACKENDS = ("local", "ray")
INSTALL_RAY = "pip install coopsim[ray]  (or: pip install 'ray>=2.9')"

_JOB = None  # the job of this worker process (local backend)


def _init_worker(job, driver_alive) -> None:
    global _JOB
    _JOB = job
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # and SIGTERM, sent to the process group
    threading.Thread(target=_exit_with_driver, args=(driver_alive,), daemon=True).start()


def _exit_with_driver(driver_alive) -> None:
    """End this worker when the driver's process ends (killed by SIGKILL included):
    ``driver_alive`` is the read end of a pipe only the driver writes to, so it reads
    EOF then. Without this an orphaned worker waits for work forever, holding the
    driver's stdout and stderr open."""
    try:
        driver_alive.recv()
    except (EOFError, OSError):
        pass
    os._exit(1)


def _call(fn: Callable, args: tuple):
    return fn(_JOB, *args)


PRELOAD = ["coopsim.sweep.task", "coopsim.runner"]


def _context():
    """forkserver where there is one, else spawn: no fork of a driver that may run
    threads (Ray's, tqdm's). The fork server imports coopsim once (``PRELOAD``), so a
    pool starts in tens of milliseconds instead of each worker importing it again.
    As with any multiprocessing, a script that runs a sweep with more than one worker
    needs the ``if __name__ == "__main__":`` guard."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


class LocalBackend:
    """A ``ProcessPoolExecutor`` over this machine's cores; one worker runs in-process."""

    name = "local"

    def __init__(self, workers: int | None = None):
        if workers is not None and workers < 1:
            raise ConfigError("--workers", "must be at least 1", value=workers)
        self.workers = workers or os.cpu_count() or 1

    def __enter__(self) -> LocalBackend:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def imap(self, fn: Callable, job, tasks: Iterable[tuple]) -> Iterator:
        tasks = list(tasks)
        if self.workers == 1 or len(tasks) <= 1:
            for args in tasks:
                yield fn(job, *args)
            return
        ctx = _context()
        alive_r, alive_w = ctx.Pipe(duplex=False)  # closed when this process ends
        pool = ProcessPoolExecutor(
            min(self.workers, len(tasks)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(job, alive_r),
        )
        finished = False
        try:
            pending = {pool.submit(_call, fn, args) for args in tasks}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    try:
                        result = f.result()
                    except BrokenProcessPool:
                        raise ConfigError(
                            "--workers",
                            "a sweep worker process died (killed, or out of memory) during a run",
                            hint="the rows already in the table are kept: rerun with "
                            "--resume, with fewer --workers if memory is short",
                        ) from None
                    yield result
            finished = True
        finally:
            workers = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=finished, cancel_futures=True)
            if not finished:  # their runs are dropped; they ignore SIGINT and SIGTERM
                for proc in workers:
                    proc.kill()
            alive_r.close()
            alive_w.close()


class RayBackend:
    """Ray tasks, one CPU each. ``address`` joins a running cluster (``auto``: the one
    this machine belongs to); without it a local instance with ``workers`` CPUs is
    started and shut down afterwards. The cluster's Python must be able to import
    coopsim (a local instance uses this interpreter)."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None):
        if workers is not None and workers < 1:
            raise ConfigError("--workers", "must be at least 1", value=workers)
        self.workers = workers or os.cpu_count() or 1
        self.address = address
        self._ray = None
        self._owned = False

    def __enter__(self) -> RayBackend:
        try:
            import ray
        except ImportError:
            raise ConfigError(
                "--backend", "the Ray backend needs Ray, which is not installed", hint=INSTALL_RAY
            ) from None
        self._ray = ray
        if not ray.is_initialized():
            if self.address:
                probe_address(self.address)
            try:
                if self.address:
                    ray.init(address=self.address)
                else:
                    ray.init(num_cpus=self.workers, include_dashboard=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ConfigError(
                    "--address",
                    f"could not start or join Ray: {exc}",
                    value=self.address,
                    hint="check the address (ray status), or leave --address out for a "
                    "local instance",
                ) from None
            self._owned = True
        return self

    def __exit__(self, *exc) -> None:
        if self._owned:
            self._ray.shutdown()
            self._owned = False

    def imap(self, fn: Callable, job, tasks: Iterable[tuple]) -> Iterator:
        ray = self._ray
        if ray is None:
            raise RuntimeError("enter the RayBackend (with ...) before mapping")
        remote = ray.remote(num_cpus=1)(fn)
        job_ref = ray.put(job)
        cpus = int(ray.cluster_resources().get("CPU", self.workers))
        window = 2 * max(1, cpus)
        todo = iter(tasks)
        pending: list = []
        finished = False
        try:
            for args in todo:
                pending.append(remote.remote(job_ref, *args))
                if len(pending) >= window:
                    break
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                nxt = next(todo, None)
                if nxt is not None:
                    pending.append(remote.remote(job_ref, *nxt))
                try:
                    result = ray.get(done[0])
                except ray.exceptions.RayError as exc:
                    raise ConfigError(
                        "--backend",
                        f"a Ray task failed outside the run itself: {exc}",
                        hint="the cluster's Python must import coopsim: install it there, "
                        "or pass it in a runtime_env",
                    ) from None
                yield result
            finished = True
        finally:
            if not finished:
                for ref in pending:
                    ray.cancel(ref, force=True)


PROBE_S = 5.0  # s to wait for a Ray cluster's port to answer before giving up


def _host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of a Ray address (host:port, ray://host:port, auto), or None when it
    cannot be told here (``auto`` with no cluster recorded: Ray says so at once)."""
    addr = address.strip()
    if addr.startswith("ray://"):
        addr = addr[len("ray://") :]
    elif addr in ("auto", "local"):
        try:
            from ray._private.services import canonicalize_bootstrap_address

            addr = canonicalize_bootstrap_address(addr)
        except Exception:  # a private helper of Ray: without it, Ray's own error stands
            return None
        if not addr:  # no cluster recorded (auto) or a new local one (local)
            return None
    host, sep, port = addr.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ConfigError(
            "--address",
            "expected host:port (or ray://host:port, or auto)",
            value=address,
            hint="e.g. --address 10.0.0.5:6379; `ray status` on the head node shows it",
        )
    return host.strip("[]"), int(port)


def probe_address(address: str, timeout: float = PROBE_S) -> None:
    """ConfigError within about ``timeout`` s unless a Ray cluster answers at ``address``:
    Ray itself retries a cluster it cannot reach for over a minute, and one that answers
    as something else for 20 s, printing a warning each second. First the port must
    accept a TCP connection; then (host:port addresses, not ray:// Ray Client ones) Ray's
    own GCS client must get the cluster's id from it, once, its warnings silenced."""
    import socket

    target = _host_port(address)
    if target is None:
        return
    host, port = target
    hint = (
        "check the address and that the cluster is up (ray status on its head node), "
        "or leave --address out for a local instance"
    )
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        reason = "no answer" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        raise ConfigError(
            "--address",
            f"no Ray cluster answers at {host}:{port} ({reason}, waited up to {timeout:g} s)",
            value=address,
            hint=hint,
        ) from None
    if address.strip().startswith("ray://"):
        return
    why = _not_a_gcs(host, port)
    if why is not None:
        raise ConfigError(
            "--address",
            f"no Ray cluster answers at {host}:{port}: something listens there but it did "
            f"not answer as a Ray cluster's GCS ({why})",
            value=address,
            hint=hint,
        )


# Run in a child process: Ray's GCS client aborts its process (a failed C++ check, exit 1,
# no Python exception) in some configurations, e.g. Ray 2.61 with token authentication on
# by default and no token on this machine. The child turns authentication off for its one
# call, so that it asks the server for the cluster's id whatever this machine's token
# setting is; a cluster that wants a token should answer with an authentication error,
# taken as an answer (not tried against such a cluster).
_GCS_PROBE = """
import sys
try:
    from ray._raylet import GcsClient
except ImportError:
    print("unknown"); sys.exit(0)
try:
    GcsClient(address=sys.argv[1])
except Exception as exc:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    name = type(exc).__name__
    auth = "auth" in name.lower() or "unauthenticated" in text.lower() or "rpc_code: 16" in text
    print("auth" if auth else f"error {name}: {text}")
    sys.exit(0)
print("ok")
"""


def _not_a_gcs(host: str, port: int) -> str | None:
    """Why the server at host:port is not a Ray GCS, or None if it is (or if this Ray
    cannot tell: its private GCS client is missing, or the cluster wants a token). Asked
    in a child process (``_GCS_PROBE``), its output captured, within PROBE_S + 20 s."""
    import subprocess
    import sys

    address = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    env = dict(os.environ, RAY_AUTH_MODE="disabled")
    try:
        done = subprocess.run(
            [sys.executable, "-c", _GCS_PROBE, address],
            capture_output=True,
            text=True,
            env=env,
            timeout=PROBE_S + 20.0,
        )
    except subprocess.TimeoutExpired:
        return f"no reply to Ray's GCS client within {PROBE_S + 20.0:g} s"
    lines = done.stdout.strip().splitlines()
    answer = lines[-1] if lines else ""
    if answer in ("ok", "auth", "unknown"):
        return None
    if answer.startswith("error "):
        return answer[len("error ") :]
    tail = done.stderr.strip().splitlines()
    return f"Ray's GCS client exited with code {done.returncode}" + (
        f": {tail[-1][:200]}" if tail else ""
    )


def make_backend(name: str, workers: int | None = None, address: str | None = None):
    if name == "local":
        if address:
            raise ConfigError("--address", "only the ray backend joins a cluster", value=address)
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend(workers, address)
    raise ConfigError("--backend", f"unknown backend; one of {', '.join(BACKENDS)}", value=name)

"""The sweep on Ray: each run a Ray task on any node, its results in the driver's --out (`sweep --backend ray`).

    python -m uavbs_marl.sweep --quick --backend ray                      # Ray started here, on this machine
    python -m uavbs_marl.sweep --backend ray --address HEAD_IP:6379       # an existing cluster (`ray start`, `ray up`)

The plan, the run directories, the progress lines, the resume and the report are the local backend's (plans.py,
executor.py): this module only replaces the trainer process of a run by a Ray task, behind the executor's `Backend`
interface (`launch`, `poll`, `signal`, `collect`), so the sweep's scheduling and stop logic are the same code for
both.

What a task does: in a scratch folder of its node it runs the same `python -m uavbs_marl.train` the local backend
runs (one core: OMP/MKL threads 1, num_cpus=1), fresh from the run's config or resumed from the run directory the
driver sends it. It streams back a *snapshot* each time the trainer writes a checkpoint, and one at the end:

- the files that changed since the last snapshot (config.toml, the checkpoints, then the figures and summary.json:
  `rundir.run_files`, whose checkpoints are every registered learner's, a plugin's too);
- of metrics.csv only the bytes appended since the last snapshot, zlib-compressed (the whole file, compressed, only
  where the trainer rewrote it: after a resume's cut-back). metrics.csv is the one file that grows without bound (a
  row per episode: 10^6 rows for a tabular run), so every byte of it crosses the network once, at a checkpoint,
  where it is needed: the driver then holds a run directory that resumes from that checkpoint anywhere.

No shared filesystem is assumed. The driver is the only writer of --out: it holds the run directory's lock
(rundir.RunLock) while the task runs and applies a snapshot in the trainer's own order (metrics rows appended and
fsynced before the checkpoint, which is written atomically; summary.json last), so a driver killed mid-snapshot
leaves a run directory that resumes.

Faults: tasks run with Ray's retries off (max_retries=0: a blind retry would start the run over); the driver
retries instead. When a worker process or a node dies (or the task otherwise fails), the run is submitted again,
with the run directory as the driver has it: from its last checkpoint that reached the driver, else from the
start. Exact resume (train.py) makes the result the same as an uninterrupted run's. A dead attempt's late
snapshots cannot mix in: each attempt is a stream of its own, dropped once it failed.

Stop (Ctrl-C, SIGTERM): the executor's logic, unchanged: `signal(job, SIGTERM)` reaches the task through a small
actor on the driver's node, the task forwards it to its trainer, which writes its checkpoint; the last snapshot
carries it. SIGKILL (a second Ctrl-C, or the grace ran out) cancels the task: the run resumes from its last
snapshot.

The nodes need this package installed at the same version as the driver (checked: a task on a node with other
sources fails with a message naming the node), its dependencies, and ray at the driver's version.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
import zlib
from pathlib import Path

from . import checkpoint, rundir
from .config import load_config
from .executor import Backend, Job, Launch
from .orphan import guarded
from .validation import ConfigError

PACKAGE_DIR = Path(__file__).resolve().parent

ATTEMPTS = 4  # per run: the first and up to 3 retries after faults
WATCH_S = 0.25  # how often a task looks for a new checkpoint
CONTROL_S = 1.0  # how often a task asks whether the sweep is stopping
LOG_TAIL = 1_000_000  # bytes of the trainer's output returned with its result


def require_ray():
    """ray, or a clear message of how to get it."""
    try:
        import ray
    except ImportError:
        raise SystemExit("error: --backend ray needs Ray: pip install -e '.[ray]'") from None
    return ray


def source_digest() -> str:
    """A digest of this package's Python sources: a node running other code would give other numbers."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


# --------------------------------------------------------------------------------------------------
# on the node: the task


def snapshot_files() -> tuple[str, ...]:
    """The files a snapshot carries whole, in the order they are applied (config.toml first, summary.json last);
    metrics.csv travels as the bytes appended to it, the marker is the driver's own."""
    return tuple(name for name in rundir.run_files() if name not in (rundir.METRICS, rundir.MARKER))


def _signature(path: Path):
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


class _Watcher:
    """What of a run directory (being written by a trainer) the driver has not seen yet."""

    def __init__(self, run_dir: Path):
        self.dir = run_dir
        self.files, self.checkpoints = snapshot_files(), rundir.checkpoint_files()
        self.sent = {name: _signature(run_dir / name) for name in self.files}  # what the driver holds already
        metrics = run_dir / rundir.METRICS
        self.metrics_ino = _signature(metrics)[0] if metrics.exists() else None
        self.metrics_sent = metrics.stat().st_size if metrics.exists() else 0

    def checkpoint_written(self) -> bool:
        return any(_signature(self.dir / n) != self.sent[n] for n in self.checkpoints)

    def snapshot(self) -> dict:
        files = {}
        for name in self.files:  # first the files, then metrics.csv: its rows are flushed before each checkpoint
            sig = _signature(self.dir / name)
            if sig is not None and sig != self.sent[name]:
                try:
                    with open(self.dir / name, "rb") as fh:
                        st = os.fstat(fh.fileno())
                        files[name] = fh.read()
                except FileNotFoundError:
                    continue
                self.sent[name] = (st.st_ino, st.st_mtime_ns, st.st_size)
        snap = {"files": files, "metrics": None}
        path = self.dir / rundir.METRICS
        if path.exists():
            with open(path, "rb") as fh:
                ino = os.fstat(fh.fileno()).st_ino
                if ino != self.metrics_ino:  # rewritten (a resume cut it back): the whole file
                    data, offset = fh.read(), None
                else:
                    fh.seek(self.metrics_sent)
                    data, offset = fh.read(), self.metrics_sent
            if data or offset is None:
                snap["metrics"] = {"offset": offset, "data": zlib.compress(data, 1)}
            self.metrics_ino = ino
            self.metrics_sent = (offset or 0) + len(data)
        return snap


def _unpack(archive: bytes, run_dir: Path) -> None:
    allowed = rundir.resume_files()
    with tarfile.open(fileobj=io.BytesIO(archive), mode="r:gz") as tar:
        for member in tar.getmembers():
            if not member.isfile() or member.name not in allowed:  # only plain files of ours, by name
                raise ValueError(f"unexpected entry {member.name!r} in a run directory's archive")
            (run_dir / member.name).write_bytes(tar.extractfile(member).read())


def run_task(name: str, config_text: str | None, archive: bytes | None, digest: str, control):
    """The Ray task of one run (a generator: a snapshot per checkpoint, then the final one with "rc" and "log")."""
    import ray

    here = ray.get_runtime_context().get_node_id()
    if source_digest() != digest:
        raise RuntimeError(f"node {here} runs other uavbs_marl sources ({PACKAGE_DIR}) than the driver: "
                           "install the driver's version on every node")
    scratch = Path(tempfile.mkdtemp(prefix="uavbs-ray-"))
    try:
        run_dir = scratch / name
        cmd = [sys.executable, "-m", "uavbs_marl.train", "--quiet"]
        if archive is not None:
            (run_dir).mkdir()
            _unpack(archive, run_dir)
            rundir.write_marker(run_dir)
            cmd += ["--resume", str(run_dir)]
        else:
            (scratch / "config.toml").write_text(config_text)
            cmd += ["--config", str(scratch / "config.toml"), "--out", str(run_dir)]
        watcher = _Watcher(run_dir)
        package_root = str(PACKAGE_DIR.parent)  # the code just checked, nothing else
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
                   PYTHONPATH=os.pathsep.join([package_root, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
        log_path = scratch / "train.log"
        with log_path.open("w") as log:
            proc = subprocess.Popen(guarded(cmd), stdout=log, stderr=subprocess.STDOUT, env=env, cwd=scratch,
                                    start_new_session=True)
        signalled, asked_at = None, 0.0
        try:
            while proc.poll() is None:
                time.sleep(WATCH_S)
                if watcher.checkpoint_written():
                    yield watcher.snapshot()
                if signalled is None and time.monotonic() - asked_at > CONTROL_S:
                    asked_at = time.monotonic()
                    try:
                        signalled = ray.get(control.signal_of.remote(name), timeout=10)
                    except Exception:  # the driver's node is unreachable for now: it will cancel us if it must
                        signalled = None
                    if signalled:
                        os.killpg(proc.pid, signalled)
        finally:
            if proc.poll() is None:  # the task is being torn down: no trainer goes on without it
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        final = watcher.snapshot()
        final["rc"] = proc.returncode
        final["log"] = log_path.read_bytes()[-LOG_TAIL:].decode(errors="replace")
        final["node"] = here
        yield final
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


class Control:
    """An actor on the driver's node: the stop signal for each run, asked for by its task."""

    def __init__(self):
        self.signals: dict[str, int] = {}

    def send(self, name: str, sig: int) -> None:
        self.signals[name] = int(sig)

    def signal_of(self, name: str) -> int | None:
        return self.signals.pop(name, None)


# --------------------------------------------------------------------------------------------------
# on the driver


def apply_snapshot(run_dir: Path, snap: dict) -> None:
    """Write a snapshot into the driver's run directory (its lock held): the trainer's own order, so that a kill
    at any point leaves a directory that resumes (metrics rows at least up to the checkpoint, which is atomic)."""
    files = snap["files"]
    if rundir.CONFIG in files:
        rundir.atomic_write(run_dir / rundir.CONFIG, files[rundir.CONFIG])
    m = snap.get("metrics")
    if m is not None:
        data = zlib.decompress(m["data"])
        path = run_dir / rundir.METRICS
        if m["offset"] is None:
            rundir.atomic_write(path, data)
        else:
            have = path.stat().st_size if path.exists() else 0
            if have != m["offset"]:  # cannot happen while the driver is the only writer: refuse rather than guess
                raise RuntimeError(f"{path} holds {have} bytes where the task continues it at byte {m['offset']}")
            with path.open("ab") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
    for name in snapshot_files():
        if name in files and name != rundir.CONFIG:
            rundir.atomic_write(run_dir / name, files[name])


def pack(run_dir: Path) -> bytes:
    """The files a resume needs, as a gzipped tar (each as a plain file, by its name)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz", compresslevel=1) as tar:
        for name in rundir.resume_files():
            if (run_dir / name).is_file():
                tar.add(run_dir / name, arcname=name, recursive=False)
    return buf.getvalue()


class RayTrainer:
    """A run's Ray task as the sweep sees a trainer process: `poll()`, `returncode`, `signal_group(sig)`.

    Holds the run directory's lock from start to end; applies the task's snapshots as they come; resubmits the run
    (from what reached the driver) when its task fails, up to ATTEMPTS times."""

    def __init__(self, backend: RayBackend, job: Job, rd: rundir.RunDir, config_text: str | None):
        self.backend, self.job, self.rd, self.config_text = backend, job, rd, config_text
        self.name, self.log = job.run.name, job.log
        self.returncode: int | None = None
        self.attempts = 0
        self.killed = self.stopping = False
        self._submit()

    def _submit(self) -> None:
        ray = self.backend.ray
        self.attempts += 1
        run_dir = self.rd.path
        resume = (run_dir / rundir.CONFIG).exists()  # a snapshot reached us: resume from it
        self.stream = self.backend.task.remote(self.name, None if resume else self.config_text,
                                               pack(run_dir) if resume else None, self.backend.digest,
                                               self.backend.control)
        self._ray = ray

    def poll(self) -> int | None:
        if self.returncode is not None:
            return self.returncode
        ray = self._ray
        try:
            while self.stream.next_ready():
                snap = ray.get(next(self.stream))
                apply_snapshot(self.rd.path, snap)
                if "rc" in snap:
                    self._write_log(snap["log"], f"(on node {snap['node']}, attempt {self.attempts})")
                    self._end(snap["rc"])
                    return self.returncode
        except ray.exceptions.RayError as err:
            self._failed(err)
        except StopIteration:  # the stream ended without a result: the task was torn down
            self._failed(RuntimeError("the task ended without a result"))
        return self.returncode

    def _failed(self, err: Exception) -> None:
        what = f"{type(err).__name__}: {str(err).strip().splitlines()[0][:300] if str(err).strip() else ''}"
        if self.killed or self.stopping:  # the sweep is stopping: the run resumes on the next one
            self._end(-signal.SIGKILL)
            return
        if self.attempts >= ATTEMPTS:
            self._write_log(f"attempt {self.attempts} failed ({what}); no attempt left\n", "")
            self._end(1)
            return
        episodes = _checkpoint_episode(self.rd.path)
        where = f"from its checkpoint at episode {episodes:,}" if episodes else "from the start"
        self.job.note += f" (retried {where} after {type(err).__name__})"  # said in the run's progress line
        self._write_log(f"attempt {self.attempts} failed ({what}); retrying {where}\n", "")
        self._submit()

    def _write_log(self, text: str, header: str) -> None:
        with self.log.open("a") as fh:
            if header:
                fh.write(f"--- ray task {header}\n")
            fh.write(text)

    def _end(self, rc: int) -> None:
        self.returncode = rc
        self.rd.close()

    def signal_group(self, sig: int) -> None:
        """SIGTERM: the trainer is told (through the Control actor) and writes its checkpoint; SIGKILL: the task is
        cancelled, the run resumes from its last snapshot."""
        if self.returncode is not None:
            return
        if sig == signal.SIGKILL:
            self.killed = True
            self._ray.cancel(self.stream, force=True)
        else:
            self.stopping = True
            self.backend.control.send.remote(self.name, int(sig))


def _checkpoint_episode(run_dir: Path) -> int:
    """The episode of the run directory's verified checkpoint, for the retry's message (0: none, or unreadable,
    in which case the trainer's resume says why)."""
    try:
        config = load_config(run_dir / rundir.CONFIG).to_dict()
        for kind in checkpoint.FORMATS:
            if checkpoint.checkpoint_path(run_dir, kind).exists():
                return int(checkpoint.load(run_dir, kind, config)[1].get("episode", 0))
    except Exception:
        pass
    return 0


CONNECT_S = 5.0  # the bounded attempt to reach a cluster's head before Ray is asked to connect


class AddressError(ConfigError):
    """--address names no cluster that can be reached."""


def check_address(address: str, flag: str = "--address") -> None:
    """Refuse, within CONNECT_S seconds, an --address that is not HOST:PORT (or ray://HOST:PORT), names no host, or
    where nothing answers: Ray itself would hang for minutes or fail with a traceback."""
    rest = address.strip()
    if rest.startswith("ray://"):
        rest = rest[len("ray://"):]
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536 or any(c.isspace() for c in rest) \
            or "/" in rest:
        raise AddressError(flag, address, "must be HOST:PORT, the Ray cluster's head (e.g. 10.0.0.5:6379)")
    try:
        with socket.create_connection((host, int(port)), timeout=CONNECT_S) as sock:
            grpc = _speaks_grpc(sock)
    except socket.gaierror:
        raise AddressError(flag, address, f"names no host that can be found ({host})") from None
    except ConnectionRefusedError:
        raise AddressError(flag, address, "is closed: nothing listens there (is the cluster started? ray start "
                                          "--head)") from None
    except TimeoutError:
        raise AddressError(flag, address, f"did not answer within {CONNECT_S:g} s (unreachable)") from None
    except OSError as err:
        raise AddressError(flag, address, f"cannot be reached ({err.strerror or err})") from None
    if not grpc:
        raise AddressError(flag, address, f"answers, but not as a Ray head does (no gRPC within {CONNECT_S:g} s): is "
                                          "it the port of `ray start --head` (default 6379)?")


HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"  # and an empty SETTINGS


def _speaks_grpc(sock: socket.socket) -> bool:
    """Does the server at the other end answer an HTTP/2 client preface with its SETTINGS frame (as every gRPC
    server, Ray's GCS and Ray Client's among them, does) within the socket's timeout? A port of anything else
    (no answer, or another protocol's) would leave ray.init waiting for minutes."""
    try:
        sock.sendall(HTTP2_PREFACE)
        head = b""
        while len(head) < 9:
            chunk = sock.recv(9 - len(head))
            if not chunk:
                return False
            head += chunk
    except OSError:
        return False
    return head[3] == 0x04  # the frame type: SETTINGS


# Ray waits a fixed 30 s for a new local node's raylet to register with its GCS (ray/_private/node.py), and the
# raylet a fixed 15 s or so for its Python agents' port files (node_manager.cc); a busy machine (a laptop running
# other work, a test suite beside it) can miss either: "The current node timed out during startup". A slow machine
# is no error here: the start is tried again, after the failed start's processes (this process's children, since no
# trainer runs yet) are ended, and said in one line each time. (Neither wait can be set: on a machine loaded about
# 5 times over its cores every try can still miss it.)
LOCAL_START_TRIES = 3
NODE_START_TIMEOUT = "timed out during startup"


def start_local(ray, workers: int | None, kwargs: dict, tries: int = LOCAL_START_TRIES) -> None:
    """ray.init of a new local instance ("local": never one found running on this host, another user's or another
    sweep's), tried again where Ray's own startup deadline passed."""
    for attempt in range(1, tries + 1):
        try:
            ray.init(address="local", num_cpus=workers, **kwargs)
            return
        except Exception as err:  # Ray raises a bare Exception for it
            if NODE_START_TIMEOUT not in str(err) or attempt == tries:
                raise
        end_ray_children()
        ray.shutdown()
        print(f"ray: the local instance did not start within Ray's own deadlines (a busy machine?): starting it again "
              f"(try {attempt + 1} of {tries})", file=sys.stderr, flush=True)


def end_ray_children(grace: float = 10.0) -> None:
    """End the Ray processes this process started (a failed start leaves its GCS and raylet running)."""
    import psutil  # Ray's own copy: importing ray puts ray/thirdparty_files on sys.path

    def is_ray(p) -> bool:
        try:
            return any(f"{os.sep}ray{os.sep}" in part for part in p.cmdline())
        except psutil.Error:
            return False

    children = [p for p in psutil.Process().children(recursive=True) if is_ray(p)]
    for p in children:
        try:
            p.terminate()
        except psutil.Error:
            pass
    _, alive = psutil.wait_procs(children, timeout=grace)
    for p in alive:
        try:
            p.kill()
        except psutil.Error:
            pass


class RayBackend(Backend):
    """Ray for one sweep: connected (or started) on entering, shut down on leaving; `launch` starts a run's trainer as a
    Ray task (a `RayTrainer`, the job's handle), `poll` and `signal` go to it, `collect` reads the run directory the
    driver holds (the task's snapshots applied: the executor's own)."""

    def __init__(self, address: str | None, workers: int | None):
        self.address, self.workers = address, workers

    def __enter__(self) -> RayBackend:
        if self.address and self.address.rsplit(":", 1)[0] in ("127.0.0.1", "localhost", "::1", "[::1]"):
            # A cluster on this host's loopback (`ray start --head --node-ip-address 127.0.0.1`): on Linux, Ray
            # replaces 127.0.0.1 by the host's network address, where that cluster does not listen; this flag
            # (read when ray is imported) makes it keep the loopback address.
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        self.ray = ray = require_ray()
        kwargs = dict(include_dashboard=False, log_to_driver=False, logging_level="WARNING")
        if self.address:
            check_address(self.address)
            try:
                ray.init(address=self.address, **kwargs)
            except (ConnectionError, RuntimeError, ValueError, TimeoutError) as err:  # reachable, but no Ray head
                text = str(err).strip().splitlines()
                raise AddressError("--address", self.address, "is no Ray cluster that accepts this driver ("
                                   + (text[0][:200] if text else type(err).__name__) + ")") from None
        else:
            # Ray's own processes started here ignore Ctrl-C, which a terminal sends to the sweep's whole process
            # group: the sweep handles it (its trainers stop with a checkpoint that still has to reach it)
            old = signal.signal(signal.SIGINT, signal.SIG_IGN)
            try:
                start_local(ray, self.workers, kwargs)
            finally:
                signal.signal(signal.SIGINT, old)
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        here = ray.get_runtime_context().get_node_id()
        self.control = ray.remote(num_cpus=0, max_restarts=-1)(Control).options(
            scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False)).remote()
        self.task = ray.remote(run_task).options(num_cpus=1, max_retries=0, retry_exceptions=False,
                                                 num_returns="streaming")
        self.digest = source_digest()
        return self

    def cpus(self) -> int:
        return int(self.ray.cluster_resources().get("CPU", 1))

    def describe(self) -> str:
        nodes = [n for n in self.ray.nodes() if n.get("Alive")]
        where = f"the cluster at {self.address}" if self.address else "a Ray instance started here"
        return f"ray: {where}, {len(nodes)} node(s), {self.cpus()} CPUs"

    def __exit__(self, *exc) -> bool:
        self.ray.shutdown()
        return False

    def launch(self, launch: Launch) -> Job:
        """The trainer of launch.run_dir as a Ray task: the same trainer command as launch.cmd, on some node, fresh
        from launch.config (its text travels) or, where that is None, resumed from the run directory (it travels)."""
        run_dir, config_path = launch.run_dir, launch.config
        if config_path is None:
            rd = rundir.open_existing(str(run_dir), "--out")
        else:
            rd = rundir.create(str(run_dir), force=True)
        try:
            job = Job.of(launch)
            job.handle = RayTrainer(self, job, rd, config_path.read_text() if config_path is not None else None)
            return job
        except BaseException:
            rd.close()
            raise

    def poll(self, job: Job) -> int | None:
        return job.handle.poll()

    def signal(self, job: Job, sig: int) -> None:
        job.handle.signal_group(sig)

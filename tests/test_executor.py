"""The executor's loop (executor.run_chains) on a fake backend: no process, no Ray, only the four operations of
executor.Backend (launch, poll, signal, collect), each call recorded. Chains in order, a skipped run passed over, and
the stop: SIGTERM to every trainer, SIGKILL to those still running when asked again, nothing new started."""

import inspect
import signal

import pytest

from uavbs_marl import distributed, executor
from uavbs_marl.plans import Run


class FakeBackend(executor.Backend):
    """Trainers that end after `ticks` polls (exit 0); on SIGTERM an obedient one ends at its next poll (exit 130), a
    stubborn one goes on; SIGKILL ends any (exit -9)."""

    def __init__(self, ticks: dict[str, int], stubborn=(), on_launch=None, on_signal=None):
        self.ticks, self.stubborn = ticks, set(stubborn)
        self.on_launch, self.on_signal = on_launch, on_signal
        self.calls: list[tuple] = []
        self.launched: list[executor.Launch] = []

    def launch(self, launch):
        self.calls.append(("launch", launch.run.name))
        self.launched.append(launch)
        job = executor.Job.of(launch, {"left": self.ticks[launch.run.name], "rc": None})
        if self.on_launch:
            self.on_launch(self)
        return job

    def poll(self, job):
        state = job.handle
        if state["rc"] is None:
            state["left"] -= 1
            if state["left"] <= 0:
                state["rc"] = 0
        return state["rc"]

    def signal(self, job, sig):
        self.calls.append(("signal", job.run.name, sig))
        state = job.handle
        if state["rc"] is None:
            if sig == signal.SIGKILL:
                state["rc"] = -signal.SIGKILL
            elif job.run.name not in self.stubborn:
                state["left"] = 0  # writes its checkpoint, ends at the next poll
                state["end_rc"] = 130
        if self.on_signal:
            self.on_signal(self, job, sig)

    def collect(self, job, returncode, stopping):
        self.calls.append(("collect", job.run.name, returncode, stopping))
        if stopping and (returncode == 130 or returncode < 0):
            return "stopped", f"stopped (exit {returncode})"
        return ("ok", "fine") if returncode == 0 else ("failed", f"FAILED (exit {returncode})")


class Obedient(FakeBackend):
    def poll(self, job):
        state = job.handle
        if state["rc"] is None and "end_rc" in state:
            state["rc"] = state["end_rc"]
        return super().poll(job)


def runs(*names):
    return [Run("tiny", "tabular", v, 0, 10) for v in names]


def prepare_with(skipped=()):
    prepared = []

    def prepare(run, out, config_dir, sp=None):
        prepared.append(run.name)
        if run.variant in skipped:
            return "skipped (done)"
        return executor.Launch(run, ["trainer", run.name], out / run.name, None, out / "_logs" / f"{run.name}.log",
                               " (a note)")

    return prepare, prepared


@pytest.fixture(autouse=True)
def no_sleep(monkeypatch):
    monkeypatch.setattr(executor, "POLL_S", 0.0)


def test_the_chains_run_in_order_on_the_backend_and_a_skipped_run_is_passed_over(tmp_path, capsys):
    a1, a2, b, c, d = runs("a1", "a2", "b", "c", "d")
    backend = Obedient({a1.name: 1, a2.name: 1, b.name: 3, d.name: 1})
    prepare, prepared = prepare_with(skipped=("c",))
    counts = executor.run_chains([[a1, a2], [b], [c], [d]], tmp_path, tmp_path, workers=2,
                                 interrupt=executor.Interrupt(), backend=backend, prepare=prepare)
    assert backend.calls == [("launch", a1.name), ("launch", b.name), ("collect", a1.name, 0, False),
                             ("launch", a2.name), ("collect", a2.name, 0, False), ("launch", d.name),
                             ("collect", b.name, 0, False), ("collect", d.name, 0, False)]
    assert prepared == [a1.name, b.name, a2.name, c.name, d.name]  # a2 only once a1 is done
    assert [launch.cmd for launch in backend.launched] == [["trainer", r.name] for r in (a1, b, a2, d)]
    assert counts == {"done": 5, "failed": 0, "skipped": 1, "locked": 0, "ok": 4, "total": 5, "stopped": []}
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 5 and out[0].startswith(f"[  1/5] {a1.name}") and out[0].endswith("  fine")
    assert any(line.startswith(f"[  3/5] {c.name}") and line.endswith("skipped (done)") for line in out)


def test_a_failed_run_ends_its_chain(tmp_path, capsys):
    a1, a2, b = runs("a1", "a2", "b")

    class Failing(Obedient):
        def poll(self, job):
            rc = super().poll(job)
            return 1 if rc == 0 and job.run is a1 else rc

    backend = Failing({a1.name: 1, a2.name: 1, b.name: 1})
    prepare, prepared = prepare_with()
    counts = executor.run_chains([[a1, a2], [b]], tmp_path, tmp_path, workers=1, interrupt=executor.Interrupt(),
                                 backend=backend, prepare=prepare)
    assert prepared == [a1.name, b.name] and ("collect", a1.name, 1, False) in backend.calls
    assert counts["failed"] == 1 and counts["done"] == 2 and counts["total"] == 3


def test_on_a_stop_every_trainer_is_signalled_asked_again_the_rest_killed_and_nothing_new_starts(tmp_path, capsys):
    a, b, c = runs("a", "b", "c")
    interrupt = executor.Interrupt()

    def stop_once_two_run(backend):
        if len(backend.launched) == 2:
            interrupt.signum = signal.SIGTERM  # as the handler does

    def insist_after_the_last_sigterm(backend, job, sig):
        if sig == signal.SIGTERM and job.run is b:
            interrupt.insist = True  # a second Ctrl-C

    backend = Obedient({a.name: 1000, b.name: 1000, c.name: 1}, stubborn=(b.name,), on_launch=stop_once_two_run,
                       on_signal=insist_after_the_last_sigterm)
    prepare, prepared = prepare_with()
    counts = executor.run_chains([[a], [b], [c]], tmp_path, tmp_path, workers=2, interrupt=interrupt,
                                 backend=backend, prepare=prepare)
    assert backend.calls == [("launch", a.name), ("launch", b.name),
                             ("signal", a.name, signal.SIGTERM), ("signal", b.name, signal.SIGTERM),
                             ("signal", b.name, signal.SIGKILL),  # a has ended by then: it gets no SIGKILL
                             ("collect", a.name, 130, True), ("collect", b.name, -signal.SIGKILL, True)]
    assert prepared == [a.name, b.name]  # c: never prepared, never launched
    assert counts["stopped"] == [a.name, b.name] and counts["done"] == 0 and counts["total"] == 3
    err = capsys.readouterr().err
    assert "SIGTERM: starting no new run; 2 running trainer(s) told to write a checkpoint and stop" in err
    assert "asked again: killing 1 trainer(s)" in err


def test_after_the_grace_the_trainers_still_running_are_killed(tmp_path, monkeypatch, capsys):
    a, b = runs("a", "b")
    interrupt = executor.Interrupt()
    monkeypatch.setattr(executor, "STOP_GRACE_S", -1.0)  # passed at once

    def stop(backend):
        interrupt.signum = signal.SIGINT

    backend = Obedient({a.name: 1000, b.name: 1000}, stubborn=(a.name,), on_launch=stop)
    counts = executor.run_chains([[a], [b]], tmp_path, tmp_path, workers=2, interrupt=interrupt, backend=backend,
                                 prepare=prepare_with()[0])
    assert backend.calls == [("launch", a.name), ("signal", a.name, signal.SIGTERM), ("signal", a.name, signal.SIGKILL),
                             ("collect", a.name, -signal.SIGKILL, True)]
    assert counts["stopped"] == [a.name] and counts["total"] == 2
    assert "still running after -1.0 s: killing 1 trainer(s)" in capsys.readouterr().err


def test_the_default_backend_is_local_and_both_backends_are_backends():
    default = inspect.signature(executor.run_chains).parameters["backend"].default
    assert isinstance(default, executor.LocalBackend)
    assert issubclass(executor.LocalBackend, executor.Backend) and issubclass(distributed.RayBackend, executor.Backend)
    assert {"launch", "poll", "signal"} == executor.Backend.__abstractmethods__


def test_a_local_ray_start_that_misses_rays_own_deadline_is_tried_again_and_its_processes_ended(monkeypatch, capsys):
    """Ray gives a new local node a fixed 30 s to register (a busy machine missed it: "The current node timed out
    during startup"). The start is tried again, after the failed start's processes are ended, and said in one line;
    any other error, or the last try's, is Ray's own."""
    import subprocess
    import sys
    from pathlib import Path

    pytest.importorskip("ray", reason="Ray is not installed (psutil comes with it)")
    import ray  # noqa: F401  (its copy of psutil, on sys.path once ray is imported)

    # a process standing for the failed start's raylet: a child of this process, "/ray/" in its command line
    fake_ray_dir = Path(sys.prefix) / "ray"
    left = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)", str(fake_ray_dir / "raylet")])

    class FakeRay:
        def __init__(self, errors):
            self.errors, self.calls = list(errors), []

        def init(self, **kwargs):
            self.calls.append("init")
            if self.errors:
                raise self.errors.pop(0)

        def shutdown(self):
            self.calls.append("shutdown")

    timeout = Exception("The current node timed out during startup. This could happen because ...")
    fake = FakeRay([timeout])
    try:
        distributed.start_local(fake, 2, {})
        assert left.wait(timeout=60) is not None  # ended, not left running beside the new instance
    finally:
        left.kill()
        left.wait()
    assert fake.calls == ["init", "shutdown", "init"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ray: the local instance did not start") and "try 2 of 3" in err[0]

    fake = FakeRay([timeout] * 3)
    with pytest.raises(Exception, match="timed out during startup"):
        distributed.start_local(fake, 2, {})
    assert fake.calls == ["init", "shutdown", "init", "shutdown", "init"]
    fake = FakeRay([RuntimeError("something else")])
    with pytest.raises(RuntimeError, match="something else"):
        distributed.start_local(fake, 2, {})
    assert fake.calls == ["init"]

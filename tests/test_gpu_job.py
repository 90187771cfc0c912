"""experiments/gpu_job.sh: a job started in its own session, watched until a count of
files is there (UNTIL), and stopped with its whole process group."""

import os
import shutil
import subprocess
import tarfile
import time
import uuid
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "gpu_job.sh"

pytestmark = pytest.mark.skipif(shutil.which("setsid") is None, reason="needs setsid")


@pytest.fixture
def job(tmp_path):
    name = f"test-{uuid.uuid4().hex[:8]}"
    env = {**os.environ, "OUT": str(tmp_path / "out"), "GPU_JOB_POLL_S": "0.2"}

    def call(*args, until=None, check=True):
        e = env if until is None else {**env, "UNTIL": until}
        r = subprocess.run(["bash", str(SCRIPT), *args], env=e, capture_output=True,
                           text=True, timeout=60)  # fmt: skip
        if check:
            assert r.returncode == 0, r.stderr
        return r

    yield name, call, tmp_path / "out"
    jdir = Path(f"/tmp/jaxpre-job-{name}")
    if (jdir / "pid").exists():  # never leave a job behind a failed test
        subprocess.run(["bash", str(SCRIPT), "stop", name], env=env, capture_output=True)
    shutil.rmtree(jdir, ignore_errors=True)


def _group(pgid: int) -> list[str]:
    r = subprocess.run(["ps", "-o", "pid=", "-g", str(pgid)], capture_output=True, text=True)
    return r.stdout.split()


def test_until_ends_the_watch_and_stop_ends_the_group(job):
    name, call, out = job
    cmd = "sleep 0.5; mkdir -p $JOB_OUT/g/r1; touch $JOB_OUT/g/r1/done.json; echo one; sleep 120"
    call("start", name, "0", "bash", "-c", cmd)
    pid = int(Path(f"/tmp/jaxpre-job-{name}/pid").read_text())
    assert _group(pid), "the job should be running in its own process group"
    t0 = time.monotonic()
    r = call("watch", name, "40", until="out/g/*/done.json=1")
    assert time.monotonic() - t0 < 20, "the watch should end once the file is there"
    assert "UNTIL reached" in r.stdout and "one" in r.stdout
    assert _group(pid), "a watch must not end the job"
    r = call("stop", name)
    assert f"=== {name} stopped" in r.stdout
    assert not _group(pid), "stop should end every process of the job (the sleep too)"
    with tarfile.open(out / f"{name}.tgz") as tf:
        assert "out/g/r1/done.json" in tf.getnames()
    assert "stopped by gpu_job.sh stop" in (out / f"{name}.log").read_text()


def test_watch_ends_when_the_job_does(job):
    name, call, out = job
    call("start", name, "0", "bash", "-c", "echo hello")
    r = call("watch", name, "40")
    assert f"=== {name} DONE" in r.stdout and "exit status 0" in r.stdout
    assert "hello" in (out / f"{name}.log").read_text()


@pytest.mark.parametrize(
    "args, until",
    [
        (("watch", "ten"), None),
        (("watch", "5"), "out/*.json"),
        (("watch", "5"), "out/*.json=many"),
        (("start", "0"), None),
        (("launch", "5"), None),
    ],
)
def test_bad_arguments_are_refused(job, args, until):
    name, call, _ = job
    r = call(args[0], name, *args[1:], until=until, check=False)
    assert r.returncode == 2 and "gpu_job.sh" in r.stderr + r.stdout


def test_stop_without_a_job(job):
    name, call, _ = job
    r = call("stop", name, check=False)
    assert r.returncode == 1 and "no job named" in r.stderr

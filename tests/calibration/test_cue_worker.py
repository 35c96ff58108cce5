"""The sweep's cue workers: a process answers in order what binaural_cues answers here,
hands errors back, and never outlives the sweep, even a killed one."""

import functools
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from impep.audition import binaural_cues
from impep.calibration.cue_worker import CueWorker

FS = 44100


def recording(seed, lag=8):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((FS // 2, 2)) * 0.1
    x[:, 1] = np.roll(x[:, 0], lag) * 0.7 + 0.01 * rng.standard_normal(FS // 2)
    return x.astype(np.float32)


def test_worker_processes_answer_in_order_as_binaural_cues_does():
    cues = functools.partial(binaural_cues, threads=1)
    w = CueWorker(cues, "process", workers=2)
    assert w.mode == "process"
    try:
        recs = [recording(s, lag) for s, lag in ((1, 4), (2, -6), (3, 10))]
        futs = [w.submit(r, FS) for r in recs]
        got = [f.result(timeout=60) for f in futs]
    finally:
        w.close()
    for r, g in zip(recs, got):
        ref = cues(r, FS)
        assert g.tau == ref.tau and np.array_equal(g.ild, ref.ild)
    assert got[0].tau < 0 < got[1].tau           # right lags left, then left lags right
    assert all(p.proc.returncode == 0 for p in w._procs)   # closed: exited cleanly


def test_an_error_in_the_worker_comes_back_with_its_future():
    w = CueWorker(binaural_cues, "process")
    try:
        bad = w.submit(np.zeros((10, 3), np.float32), FS)
        with pytest.raises(ValueError, match="left then right"):
            bad.result(timeout=60)
        ok = w.submit(recording(4), FS)               # the worker is still serving
        assert ok.result(timeout=60).active
    finally:
        w.close()


def test_any_other_cue_function_runs_on_a_thread():
    seen = []

    def cues(rec, fs):
        seen.append(len(rec))
        return "ok"

    w = CueWorker(cues, "process")
    try:
        assert w.mode == "thread" and w.submit(np.zeros((5, 2)), FS).result() == "ok"
    finally:
        w.close()
    assert seen == [5]
    with pytest.raises(ValueError, match="thread' or 'process"):
        CueWorker(cues, "fibre")


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:                                    # a zombie waiting for its (dead) parent is gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(sys.platform != "linux", reason="/proc and SIGKILL semantics")
def test_a_killed_sweep_leaves_no_worker_behind():
    code = ("import sys, time\n"
            "from impep.audition import binaural_cues\n"
            "from impep.calibration.cue_worker import CueWorker\n"
            "w = CueWorker(binaural_cues, 'process', workers=2)\n"
            "print(' '.join(str(p.proc.pid) for p in w._procs), flush=True)\n"
            "time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in parent.stdout.readline().split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 20
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in pids)
    finally:
        if parent.poll() is None:
            parent.kill()


def test_a_worker_process_that_dies_fails_its_jobs_with_a_clear_error():
    w = CueWorker(binaural_cues, "process")
    try:
        assert w.submit(recording(5), FS).result(timeout=60).active     # started, serving
        proc = w._procs[0].proc
        proc.kill()
        proc.wait(timeout=10)
        with pytest.raises(RuntimeError, match="cue worker process"):
            w.submit(recording(6), FS).result(timeout=10)
    finally:
        w.close()

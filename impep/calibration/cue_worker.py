"""Where the sweep's cues are extracted while the next stimulus plays: a thread, or a process.

A measurement's cues (cochlea, FFTs, selection) overlap the next
measurement's playback and journal commit. On a thread the two share the GIL: the cue
extraction's Python glue and the fake rig's renderer, SQLite and the PTU link wait for each
other between their GIL-free calls. A worker *process* has its own interpreter, so on two
cores the two run side by side (``benchmarks/bench_calibration.py --cue-mode`` times both).

The process is ``python -m impep.calibration.cue_worker`` (a fresh interpreter: nothing of
the sweep's threads or of its main script is copied into it). Jobs and results are
length-prefixed pickles on its stdin and stdout, answered in order. It ignores Ctrl-C (the
sweep decides what to do with the measurement in flight) and exits when its stdin closes:
when the sweep closes it, or when the sweep's process dies, even killed.
"""

from __future__ import annotations

import pickle
import signal
import struct
import subprocess
import sys
import threading
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import BinaryIO, Callable

_LEN = struct.Struct("<Q")


def _write(stream: BinaryIO, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_LEN.pack(len(data)))
    stream.write(data)
    stream.flush()


def _read(stream: BinaryIO):
    head = stream.read(_LEN.size)
    if len(head) < _LEN.size:
        raise EOFError
    n = _LEN.unpack(head)[0]
    data = stream.read(n)
    if len(data) < n:
        raise EOFError
    return pickle.loads(data)


def _binaural_cues_threads(cues) -> int | None:
    """``threads`` of ``cues`` if it is binaural_cues (or a partial of it with nothing but
    ``threads``), else None."""
    import functools

    from impep.audition import binaural_cues

    if cues is binaural_cues:
        return 1
    if (isinstance(cues, functools.partial) and cues.func is binaural_cues and not cues.args
            and set(cues.keywords) <= {"threads"}):
        return int(cues.keywords.get("threads", 1))
    return None


class _CueProcess:
    """One worker process and the futures of its jobs, answered in order."""

    def __init__(self, threads: int) -> None:
        self._pending: deque[Future] = deque()
        self._lock = threading.Lock()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "impep.calibration.cue_worker", str(int(threads))],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self._stderr: list[bytes] = []
        self._reader = threading.Thread(target=self._read_results, name="cue-results",
                                        daemon=True)
        self._reader.start()
        threading.Thread(target=self._drain_stderr, name="cue-stderr", daemon=True).start()

    def _drain_stderr(self) -> None:
        for line in self.proc.stderr:
            self._stderr = (self._stderr + [line])[-20:]

    def _read_results(self) -> None:
        while True:
            try:
                ok, value = _read(self.proc.stdout)
            except (EOFError, OSError, pickle.UnpicklingError):
                break
            with self._lock:
                fut = self._pending.popleft() if self._pending else None
            if fut is not None:
                (fut.set_result if ok else fut.set_exception)(value)
        # the process ended: whatever was still pending will not come
        why = b"".join(self._stderr).decode(errors="replace").strip().splitlines()
        err = RuntimeError("the cue worker process stopped" + (f": {why[-1]}" if why else ""))
        with self._lock:
            while self._pending:
                self._pending.popleft().set_exception(err)

    def submit(self, job) -> Future:
        fut: Future = Future()
        with self._lock:
            if self.proc.poll() is not None:
                raise RuntimeError("the cue worker process has stopped")
            self._pending.append(fut)
            try:
                _write(self.proc.stdin, job)
            except (BrokenPipeError, OSError) as exc:
                self._pending.pop()
                raise RuntimeError(f"the cue worker process has stopped ({exc})") from exc
        return fut

    def close(self, timeout: float) -> None:
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5.0)
        self._reader.join(timeout=5.0)


class CueWorker:
    """Runs the sweep's cue extraction off its thread.

    mode "thread": ``cues(recording, samplerate)`` on ``workers`` worker threads;
    mode "process": ``binaural_cues`` in ``workers`` worker processes, handed jobs in turn;
    ``cues`` must then be :func:`impep.audition.binaural_cues` or a
    :func:`functools.partial` of it with ``threads`` (any other function, a test's, runs on
    threads). Either way each :meth:`submit` returns a future; the sweep takes them in
    submission order.
    """

    def __init__(self, cues: Callable | None = None, mode: str = "thread", workers: int = 1,
                 timeout: float = 60.0) -> None:
        if mode not in ("thread", "process"):
            raise ValueError(f"cue worker mode must be 'thread' or 'process', got {mode!r}")
        if workers < 1:
            raise ValueError(f"cue workers must be >= 1, got {workers!r}")
        threads = _binaural_cues_threads(cues)
        if threads is None:
            mode = "thread"
        self.mode = mode
        self.timeout = float(timeout)
        if mode == "thread":
            if cues is None:
                raise ValueError("a thread cue worker needs its cue function")
            self.cues = cues
            self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="cues")
            return
        self._procs = [_CueProcess(threads) for _ in range(workers)]
        self._turn = 0

    def submit(self, recording, samplerate: float) -> Future:
        if self.mode == "thread":
            return self._pool.submit(self.cues, recording, samplerate)
        proc = self._procs[self._turn % len(self._procs)]
        self._turn += 1
        return proc.submit((recording, float(samplerate)))

    def close(self) -> None:
        if self.mode == "thread":
            self._pool.shutdown(wait=True)
            return
        for p in self._procs:
            p.close(self.timeout)


def _serve(threads: int) -> int:
    """The worker process: jobs from stdin, cues to stdout, until stdin closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    out = sys.stdout.buffer
    sys.stdout = sys.stderr                     # stray prints must not corrupt the protocol
    from impep.audition import binaural_cues

    stdin = sys.stdin.buffer
    while True:
        try:
            recording, samplerate = _read(stdin)
        except EOFError:
            return 0
        try:
            result = (True, binaural_cues(recording, samplerate, threads=threads))
        except Exception as exc:                # handed to the sweep with its future
            result = (False, exc)
        _write(out, result)


if __name__ == "__main__":
    sys.exit(_serve(int(sys.argv[1]) if len(sys.argv) > 1 else 2))

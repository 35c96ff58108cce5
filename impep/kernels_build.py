"""Build the compiled kernels a live run uses, once, ahead of the run, saying so.

numba compiles each kernel the first time it is called and keeps the machine code in its cache
(``cache=True``: the package's ``__pycache__`` folders, or ``NUMBA_CACHE_DIR`` when set, or a
per-user folder when the package is read-only); later runs load it in milliseconds. A cold
cache costs minutes, which a live run must not spend after its simulated world, its devices
and its step grid have started. So the run's kernels are built here, by running what a run
runs — a few steps of the live loop on the simulated rig as fast as possible, every sensor
model, the depth pipeline and the simulators' renderers — which compiles exactly the
specialisations a run calls (no guessed signatures). A stamp beside numba's cache lists the
kernels built; :func:`missing` checks each against numba's own index (a source edit or a
numba upgrade makes it stale), so a run knows before it opens anything whether it must build.

    python -m impep.kernels_build          # or: impep-run --build-kernels
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

#: the modules whose kernels a live run on the simulated rig calls
KERNEL_MODULES = (
    "impep.kernel_math", "impep.bvm.filter_kernels", "impep.bvm.explore_kernels",
    "impep.bvm.vision_kernels", "impep.bvm.auditory_kernels", "impep.vision.stereo_kernels",
    "impep.inertial.kernels", "impep.fakes.sim.raycast_kernels",
    "impep.fakes.sim.sphere_kernels",
)
STAMP = "impep-kernels.json"
#: CPU seconds of a cold build, both processes (``impep-run --build-kernels`` on an empty
#: cache), for the announcement
COLD_BUILD_CPU_S = 190
STAMP_VERSION = 1


def _dispatchers() -> Iterator[tuple[str, object]]:
    """(module.name, dispatcher) of every cached kernel of :data:`KERNEL_MODULES` and the
    cochlea's filterbank."""
    from numba.core.registry import CPUDispatcher

    for name in KERNEL_MODULES:
        mod = importlib.import_module(name)
        for attr, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher) and obj.__module__ == name \
                    and getattr(obj, "_cache", None) is not None \
                    and type(obj._cache).__name__ != "NullCache":
                yield f"{name}.{attr}", obj
    from impep.audition.cochlea import _cascade_kernel
    yield "impep.audition.cochlea.cascade", _cascade_kernel()


def _index_fresh(disp) -> bool:
    """numba's cache index for ``disp`` exists, matches its source and holds a version."""
    try:
        return bool(disp._cache._cache_file._load_index())
    except Exception:        # a numba whose internals moved: assume a build is needed
        return False


def cache_dir() -> Path:
    """Where numba keeps the kernels of :mod:`impep.bvm.filter_kernels` (and so the stamp)."""
    from impep.bvm import filter_kernels
    return Path(filter_kernels.step_fused._cache._cache_path) \
        if hasattr(filter_kernels, "step_fused") else \
        Path(next(d for _, d in _dispatchers())._cache._cache_path)


def _stamp_path() -> Path:
    return cache_dir() / STAMP


def _identity() -> dict:
    import numba
    import numpy
    return {"version": STAMP_VERSION, "numba": numba.__version__, "numpy": numpy.__version__,
            "python": sys.version.split()[0]}


def missing() -> list[str] | None:
    """The kernels a run would have to compile now: None when no build was stamped for this
    numba, numpy and Python (which kernels a run needs is known once one was built), else
    those of the stamp whose cache is stale or gone (a source edit, a deleted cache). Loads
    no kernel: reads numba's cache indexes only."""
    try:
        stamp = json.loads(_stamp_path().read_text())
    except (OSError, ValueError):
        stamp = None
    if not isinstance(stamp, dict) or {k: stamp.get(k) for k in _identity()} != _identity():
        return None
    disps = dict(_dispatchers())
    built = [k for k in stamp.get("kernels", []) if k in disps]
    if not built:
        return None
    return [k for k in built if not _index_fresh(disps[k])]


@dataclass
class _Progress:
    """Reports each kernel numba compiles, and the elapsed time, as lines to ``say``."""

    say: Callable[[str], None]
    t0: float = field(default_factory=time.monotonic)
    compiled: int = 0
    depth: int = 0
    current: str = ""
    since: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock)
    #: wall seconds between the "still compiling" lines of one long kernel
    HEARTBEAT_S = 20.0

    def elapsed(self) -> str:
        s = int(time.monotonic() - self.t0)
        return f"{s // 60}:{s % 60:02d}"

    def on_start(self, name: str) -> None:
        with self.lock:
            self.depth += 1
            if self.depth == 1:
                self.current, self.since = name, time.monotonic()
                self.say(f"  [{self.elapsed()}] compiling {name} ({self.compiled} done)")

    def heartbeat(self, stop: threading.Event) -> None:
        """A line every HEARTBEAT_S while one kernel compiles (some take a minute)."""
        while not stop.wait(self.HEARTBEAT_S):
            with self.lock:
                if self.depth and time.monotonic() - self.since >= 0.9 * self.HEARTBEAT_S:
                    self.say(f"  [{self.elapsed()}] still compiling {self.current}")

    def on_end(self) -> None:
        with self.lock:
            self.depth -= 1
            if self.depth == 0:
                self.compiled += 1


def _listen(progress: _Progress):
    """A numba event listener feeding ``progress`` (None when this numba has no events)."""
    try:
        from numba.core import event
    except ImportError:
        return None

    class Listener(event.Listener):
        def on_start(self, ev):
            d = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
            py = getattr(d, "py_func", None)
            name = f"{py.__module__}.{py.__qualname__}" if py is not None else "a kernel"
            progress.on_start(name)

        def on_end(self, ev):
            progress.on_end()

    listener = Listener()
    event.register("numba:compile", listener)
    return lambda: event.unregister("numba:compile", listener)


def exercise(rig=None) -> None:
    """Run what a live run runs, briefly: the loop on the simulated rig (two speakers) for a
    few steps as fast as possible, which calls the filter's, the exploration's, the sensor
    models', the depth pipeline's, the cochlea's, the inertial filter's and the simulators'
    kernels with the types a run uses."""
    from impep.bvm.live import Runtime, open_rig
    from impep.config import RigConfig

    import tempfile

    rig = rig or RigConfig()
    opened = open_rig(rig, fake=True, scenario="two_speakers", rate=math.inf)
    try:
        with tempfile.TemporaryDirectory(prefix="impep-kernels-") as out:
            # with status lines, objects and snapshots: every path a run takes
            rt = Runtime(rig, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio,
                         imu=opened.imu, stereo_rig=opened.stereo_rig,
                         cue_table=opened.cue_table, scenario="two_speakers",
                         out=Path(out), status=lambda line: None, snapshot_every=1.0)
            rt.run(2.0)
    finally:
        opened.close()


def exercise_sensors(rig=None) -> None:
    """The kernels :func:`exercise` calls after the map's, called directly in the opposite
    order: the simulators' renderers, the inertial filter, the cochlea, the auditory model,
    the depth pipeline and the vision model. A second process runs this while the first
    compiles the map's filter (the longest single kernel), so on two cores the build takes
    about the filter's time; whatever it has not cached yet when the first process gets
    there, the first compiles itself (a cache is never wrong, only missed)."""
    from types import SimpleNamespace

    import numpy as np

    from impep.audition import CueStream
    from impep.bvm import AuditoryModel, Grid, VisionModel
    from impep.bvm.live import open_rig
    from impep.config import RigConfig
    from impep.inertial import VestibularFilter
    from impep.vision.stereo import StereoRig, cyclopean_depth

    rig = rig or RigConfig()
    opened = open_rig(rig, fake=True, scenario="two_speakers", rate=math.inf)
    try:
        clock = opened.world.clock
        clock.advance_to(1.0)
        frame = opened.stereo.grab(2.0)
        frame.left                                            # rendered on first read
        # (more than one of the cue stream's 50 ms buffers: the cochlea runs on each)
        block = opened.audio.read_block(max(int(rig.audio.block),
                                            int(0.2 * opened.audio.samplerate)), 2.0)
        imu = [opened.imu.read(2.0) for _ in range(3)]
        filt = VestibularFilter(n_particles=rig.inertial.n_particles, seed=rig.inertial.seed)
        filt.initialise(np.asarray(imu[0].acc, float))
        for s in imu[1:]:
            filt.update(np.asarray(s.gyr, float), np.asarray(s.acc, float), 0.01)
        CueStream(opened.audio.samplerate).push(block.data, block.t)
        grid = Grid.from_config(rig.bvm)
        table = opened.cue_table
        if table is not None:
            audition = AuditoryModel(grid, table)
            m = len(table.centre_freqs)
            audition.loglik(SimpleNamespace(tau=0.0, ild=np.zeros(m), active=True))
            z = np.zeros(grid.shape, np.float32)
            audition.add_capped(z.copy(), z.copy(), z, z, z, 0.5, 0.2)
        r = opened.stereo_rig
        small = StereoRig.from_rectified(r.focal_px / 8, r.baseline_m, 40.0, 30.0, 80, 60,
                                         lr_check=r.lr_check, refine=r.refine)
        flat = np.full((60, 80), 128, np.uint8)
        # c2f (the default) and coarse, whose λ kernels c2f's clear lines of sight use too
        for matcher in ("c2f", "coarse"):
            VisionModel(grid, prior=rig.bvm.prior_occupancy).loglik(cyclopean_depth(
                flat, flat, small.with_settings(matcher=matcher), full_resolution=False))
    finally:
        opened.close()


def _helper(say: Callable[[str], None]):
    """Start :func:`exercise_sensors` in a second process when there is a second core;
    its progress lines go to ``say``. Returns a function that waits for it."""
    import subprocess

    if (os.cpu_count() or 1) < 2:
        return lambda: None
    try:
        proc = subprocess.Popen([sys.executable, "-m", "impep.kernels_build", "--sensors"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    except OSError:
        return lambda: None

    def forward() -> None:
        for line in proc.stderr:
            if line.strip():
                say("  (second process)" + line.rstrip()[1:])
    t = threading.Thread(target=forward, daemon=True, name="kernel-build-helper")
    t.start()

    def wait() -> None:
        try:
            proc.wait(timeout=600)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        t.join(1.0)
    return wait


def build(say: Callable[[str], None] = print, rig=None, parallel: bool = True) -> float:
    """Compile (or load) every kernel a live run uses and stamp the cache. Returns the
    seconds it took. ``parallel``: a second process compiles the sensors' kernels
    meanwhile (:func:`exercise_sensors`)."""
    progress = _Progress(say)
    stop = _listen(progress)
    beat_stop = threading.Event()
    beat = threading.Thread(target=progress.heartbeat, args=(beat_stop,), daemon=True,
                            name="kernel-build-progress")
    beat.start()
    wait_helper = _helper(say) if parallel else (lambda: None)
    try:
        exercise(rig)
    finally:
        wait_helper()
        beat_stop.set()
        beat.join(1.0)
        if stop is not None:
            stop()
    built = sorted(k for k, d in _dispatchers() if d.signatures)
    stamp = dict(_identity(), kernels=built, built=time.strftime("%FT%T%z"),
                 seconds=round(time.monotonic() - progress.t0, 1))
    try:
        path = _stamp_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + f".{os.getpid()}.part")
        tmp.write_text(json.dumps(stamp, indent=1))
        os.replace(tmp, path)
    except OSError as exc:   # a read-only cache still works for this process
        say(f"  could not write {exc.filename or 'the kernel stamp'}: {exc.strerror}")
    return time.monotonic() - progress.t0


def ensure_built(say: Callable[[str], None], prog: str = "impep") -> None:
    """Build the kernels now, announced, if a run would otherwise compile them."""
    todo = missing()
    if todo == []:
        return
    what = "the compiled kernels" if todo is None else \
        f"{len(todo)} compiled kernel{'s' * (len(todo) > 1)} whose source or numba changed"
    say(f"{prog}: building {what} before the run starts (once: numba caches them beside "
        f"the package, {cache_dir().parent.parent}; a cold build takes about "
        f"{round(COLD_BUILD_CPU_S / 60)} CPU-minutes in two processes, about 2 minutes on an "
        f"idle two-core machine; 'impep-run --build-kernels' does it ahead)")
    seconds = build(say)
    say(f"{prog}: kernels built in {seconds:.0f} s; starting the run")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m impep.kernels_build",
                                description="Compile the live loop's kernels into numba's "
                                            "cache (once per machine and source version).")
    p.add_argument("--check", action="store_true",
                   help="only say which kernels are not built (exit 1 if any)")
    p.add_argument("--sensors", action="store_true",
                   help="only the sensors' and simulators' kernels (the build's second "
                        "process)")
    args = p.parse_args(argv)
    if args.sensors:
        progress = _Progress(lambda line: print(line, file=sys.stderr, flush=True))
        stop = _listen(progress)
        try:
            exercise_sensors()
        finally:
            if stop is not None:
                stop()
        return 0
    if args.check:
        todo = missing()
        print("no build stamped yet" if todo is None else "\n".join(todo) if todo else
              f"all kernels built (cache: {cache_dir()})")
        return 0 if todo == [] else 1
    say = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
    say(f"building the compiled kernels into {cache_dir()}")
    seconds = build(say)
    say(f"kernels built in {seconds:.0f} s")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""Run the benchmarks (``benchmarks/bench_*.py``) and write their tables to ``RESULTS.md``.

    python benchmarks/run_all.py [--quick] [--only NAME[,NAME...]] [--results PATH | --no-write]

Each benchmark's printed Markdown goes to the terminal as it runs and into its own section of
``benchmarks/RESULTS.md``, headed with the date, the command and the host. Sections of
benchmarks not run this time are kept as they were (each keeps its own date), so
``--only net`` refreshes one section. ``--quick`` gives each benchmark its shorter run (same
tables, fewer repetitions): ``--quick`` where it takes it, the arguments in :data:`QUICK`
otherwise. A benchmark that fails keeps its old section and makes the exit code 1.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import re
import shlex
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "RESULTS.md"

#: shorter runs of the benchmarks that have no ``--quick`` flag
QUICK = {"net": ["--seconds", "1"], "runtime": ["--steps", "20", "--live", "5", "--repeats", "1"]}

HEAD = """# Benchmark results

Written by `python benchmarks/run_all.py` (one section per benchmark, each with the date, the
command and the host it ran on). Each benchmark measures its peers side by side in the same
run: compare within a table, not across dates or hosts. No test asserts any of these times.
"""

_SECTION = re.compile(r"<!-- bench:(?P<name>[\w-]+) -->\n.*?<!-- /bench:(?P=name) -->\n",
                      re.S)


def benchmarks() -> dict[str, Path]:
    """name (``bench_<name>.py``) → path, in name order."""
    return {p.stem[len("bench_"):]: p for p in sorted(HERE.glob("bench_*.py"))}


def host_line() -> str:
    """Where the run happened: host name, CPU count, OS, Python."""
    return (f"{platform.node() or 'unknown host'}, {os.cpu_count()} CPUs, "
            f"{platform.system()} {platform.release()}, Python {platform.python_version()}")


def run_one(path: Path, args: list[str]) -> tuple[int, str]:
    """Run one benchmark, echoing its stdout while capturing it; (exit code, stdout)."""
    proc = subprocess.Popen([sys.executable, str(path), *args], stdout=subprocess.PIPE,
                            text=True, bufsize=1)
    out = []
    assert proc.stdout is not None
    for line in proc.stdout:
        sys.stdout.write(line)
        sys.stdout.flush()
        out.append(line)
    return proc.wait(), "".join(out)


def section(name: str, path: Path, args: list[str], output: str, when: _dt.datetime) -> str:
    """One benchmark's section of RESULTS.md."""
    cmd = " ".join(["python", f"benchmarks/{path.name}", *map(shlex.quote, args)])
    body = output.strip("\n")
    return (f"<!-- bench:{name} -->\n## {path.name}\n\n"
            f"Measured {when:%Y-%m-%d %H:%M} UTC with `{cmd}` on {host_line()}.\n\n"
            f"{body}\n\n<!-- /bench:{name} -->\n")


def merge(old: str, fresh: dict[str, str], order: list[str]) -> str:
    """RESULTS.md with the ``fresh`` sections replacing (or adding to) those of ``old``."""
    kept = {m["name"]: m.group(0) for m in _SECTION.finditer(old)}
    kept.update(fresh)
    names = [n for n in order if n in kept] + sorted(n for n in kept if n not in order)
    return HEAD + "\n" + "\n".join(kept[n] for n in names)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="each benchmark's shorter run")
    ap.add_argument("--only", metavar="NAMES",
                    help="comma list of benchmarks to run (net, bvm, runtime, ...); default all")
    out = ap.add_mutually_exclusive_group()
    out.add_argument("--results", type=Path, default=RESULTS, metavar="PATH",
                     help="the Markdown file to update (default benchmarks/RESULTS.md)")
    out.add_argument("--no-write", action="store_true", help="print only, write nothing")
    args = ap.parse_args(argv)

    every = benchmarks()
    names = list(every)
    if args.only:
        names = [n.strip().removeprefix("bench_").removesuffix(".py")
                 for n in args.only.split(",") if n.strip()]
        unknown = [n for n in names if n not in every]
        if unknown:
            print(f"run_all: no benchmark named {', '.join(unknown)}; there are "
                  f"{', '.join(every)}", file=sys.stderr)
            return 2
    fresh: dict[str, str] = {}
    failed = []
    for name in names:
        path = every[name]
        extra: list[str] = []
        if args.quick:
            extra = ["--quick"] if "--quick" in path.read_text() else QUICK.get(name, [])
        print(f"\n\n# {path.name}\n", flush=True)
        when = _dt.datetime.now(_dt.timezone.utc)
        rc, text = run_one(path, extra)
        if rc != 0:
            failed.append(path.name)
            continue
        fresh[name] = section(name, path, extra, text, when)
    if fresh and not args.no_write:
        old = args.results.read_text() if args.results.exists() else ""
        args.results.write_text(merge(old, fresh, list(every)))
        print(f"\nwrote {', '.join(fresh)} to {args.results}", file=sys.stderr)
    if failed:
        print(f"\nfailed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Run every benchmark (``benchmarks/bench_*.py``) in turn; each prints its Markdown table.

    python benchmarks/run_all.py [--quick]

``--quick`` is passed to the benchmarks that take it (shorter runs, same tables).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    here = Path(__file__).resolve().parent
    failed = []
    for bench in sorted(here.glob("bench_*.py")):
        print(f"\n\n# {bench.name}\n", flush=True)
        text = bench.read_text()
        args = ["--quick"] if quick and "--quick" in text else []
        rc = subprocess.call([sys.executable, str(bench), *args])
        if rc != 0:
            failed.append(bench.name)
    if failed:
        print(f"\nfailed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

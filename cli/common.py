"""What every impep command shares: exit codes, one-line errors, ``-v``, Ctrl-C.

Exit codes (docs/design.md): 0 success, 1 failure at run time, 2 bad usage or bad configuration.
An error prints one line on stderr saying what to fix; ``-v`` adds the traceback.
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import shutil
import sys
import traceback
from pathlib import Path
from typing import Callable, Sequence

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2


#: what a command's body is: parsed arguments in, exit code out
Body = Callable[[argparse.Namespace], int]


class UsageError(Exception):
    """Bad usage or bad configuration: exit 2 with this message."""


class RunFailure(Exception):
    """A failure at run time that is already explained by its message: exit 1."""


class Parser(argparse.ArgumentParser):
    """argparse that exits 2 with one line (argparse prints usage too; keep it short)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def add_verbose(parser: argparse.ArgumentParser, sub: bool = False) -> None:
    """``-v``; on a subcommand's parser (``sub``) it keeps a ``-v`` given before the
    subcommand (argparse would reset it to False)."""
    parser.add_argument("-v", "--verbose", action="store_true",
                        default=argparse.SUPPRESS if sub else False,
                        help="show debug logging and tracebacks")


#: what a results directory must have free before a run starts (a run's snapshots, pictures
#: and summary; a sweep's journal without raw recordings)
MIN_FREE_BYTES = 8 << 20


def no_space(path: Path | str, option: str = "--out") -> str:
    return f"no space left on {path}: free space or choose another {option}"


def check_out_dir(path: str | Path, option: str = "--out",
                  min_free: int = MIN_FREE_BYTES) -> Path:
    """Make sure results can be written to the directory ``path`` before anything starts:
    it is (or can be made) a directory, a file can be written in it, and ``min_free``
    bytes are free. :class:`UsageError` naming the option and the path otherwise."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{option} {p}: exists and is not a directory; give a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise UsageError(no_space(p, option)) from None
        raise UsageError(f"{option} {p}: cannot create the directory ({exc.strerror}); "
                         f"choose another") from None
    probe = p / f".impep-write-test.{os.getpid()}"
    try:
        with open(probe, "wb") as fh:    # a real write: read-only mounts, quotas, ACLs
            fh.write(b"\0" * 4096)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise UsageError(no_space(p, option)) from None
        raise UsageError(f"{option} {p}: cannot write there ({exc.strerror}); choose a "
                         f"writable directory") from None
    finally:
        try:
            probe.unlink()
        except OSError:
            pass
    free = shutil.disk_usage(p).free
    if free < min_free:
        raise UsageError(f"{no_space(p, option)} ({free // 1024} kB free, a run needs "
                         f"{min_free >> 20} MB)")
    return p


def check_out_file(path: str | Path, option: str) -> Path:
    """A file to be written (``--record run.rrd``): its directory checked as
    :func:`check_out_dir` does; the path must not be a directory."""
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{option} {p}: is a directory; give a file name")
    check_out_dir(p.parent if str(p.parent) else Path("."), option)
    return p


def run_main(prog: str, body: Body,
             parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse ``argv``, run ``body``, and turn exceptions into the exit codes above."""
    args = parser.parse_args(argv)
    from impep.sched import passive_openmp
    passive_openmp()
    verbose = bool(getattr(args, "verbose", False))
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    # imported here so that `--help` never needs the heavy parts
    from impep.config import ConfigError
    from impep.drivers.errors import DeviceError

    def fail(code: int, message: str) -> int:
        if verbose:
            traceback.print_exc()
        print(f"{prog}: {message}", file=sys.stderr)
        return code

    try:
        return int(body(args) or 0)
    except (UsageError, ConfigError) as exc:
        return fail(EXIT_USAGE, str(exc))
    except DeviceError as exc:
        return fail(EXIT_FAILURE, str(exc))
    except RunFailure as exc:
        return fail(EXIT_FAILURE, str(exc))
    except BrokenPipeError:   # the reader went away (| head): nothing left to say
        return EXIT_OK
    except OSError as exc:    # every tool says a full disk as such
        from impep.bvm.snapshot import OutputError
        if isinstance(exc, OutputError):
            return fail(EXIT_FAILURE, str(exc))
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            where = exc.filename or getattr(args, "out", None) or "the disk"
            return fail(EXIT_FAILURE, no_space(where))
        return fail(EXIT_FAILURE, f"unexpected {type(exc).__name__}: {exc} (run with -v for "
                                  f"the traceback)")
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # an unexpected failure still gets one line
        return fail(EXIT_FAILURE, f"unexpected {type(exc).__name__}: {exc} (run with -v for "
                                  f"the traceback)")

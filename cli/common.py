"""What every impep command shares: exit codes, one-line errors, ``-v``, Ctrl-C.

Exit codes (docs/design.md): 0 success, 1 failure at run time, 2 bad usage or bad configuration.
An error prints one line on stderr saying what to fix; ``-v`` adds the traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
import traceback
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


def add_verbose(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="show debug logging and tracebacks")


def run_main(prog: str, body: Body,
             parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse ``argv``, run ``body``, and turn exceptions into the exit codes above."""
    args = parser.parse_args(argv)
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
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # an unexpected failure still gets one line
        return fail(EXIT_FAILURE, f"unexpected {type(exc).__name__}: {exc} (run with -v for "
                                  f"the traceback)")

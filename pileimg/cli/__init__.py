"""The ``pileimg`` command line: a thin layer that parses arguments and calls the library.

Each sub-command lives in its own module with a ``register(subparsers)``
function that adds its parser and sets ``func`` to a callable taking the
parsed namespace and returning an exit code. The modules import nothing heavy at
the top (the library is imported inside the command functions), so that building
the parser, and ``--help``, stays fast (``benchmarks/cli_startup.py``).

Exit codes: 0 success, 2 bad input or usage, 1 internal error, 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from pileimg import __version__
from pileimg.cli._progress import show_progress
from pileimg.errors import PileimgError
from sim.errors import SimError

__all__ = ["main", "build_parser", "OneLineParser", "add_common", "add_output_policy", "out_path", "show_progress"]

log = logging.getLogger("pileimg")

# Sub-command modules, in the order they appear in --help.
_COMMANDS = ("calibrate_cmd", "init_cmd", "fit_cmd", "profiles_cmd", "analyze_cmd", "simulate_cmd", "report_cmd", "compare_cmd", "demo_cmd", "bench_cmd")

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_INTERRUPT = 0, 1, 2, 130


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (exit 2), as every other bad input.

    Parameters
    ----------
    prog, usage, description, epilog, parents, formatter_class, prefix_chars : object
        As for :class:`argparse.ArgumentParser`.
    fromfile_prefix_chars, argument_default, conflict_handler, add_help, allow_abbrev, exit_on_error : object
        As for :class:`argparse.ArgumentParser`.
    """

    def error(self, message: str) -> NoReturn:
        """Exit with status 2 and the first line of *message* on stderr (argparse calls it on bad usage).

        Parameters
        ----------
        message : str
            argparse's message.
        """
        first = message.splitlines()[0] if message else "bad arguments"
        self.exit(EXIT_INPUT, f"{self.prog}: error: {first} (see '{self.prog} --help')\n")


def out_path(text: str) -> Path:
    """argparse type of an output path: an empty one is refused (``Path("")`` would be the current directory).

    Parameters
    ----------
    text : str
        The option's value.

    Returns
    -------
    pathlib.Path
        The path.

    Raises
    ------
    argparse.ArgumentTypeError
        An empty or blank value.
    """
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path; give a file or directory name")
    return Path(text)


# Options whose values may start with '-' (``--frames -5:``), which argparse takes for options.
_DASH_VALUES = ("--frames",)


def _join_dash_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    it = iter(range(len(argv)))
    for i in it:
        a = argv[i]
        if a == "--":
            out.extend(argv[i:])
            break
        if a in _DASH_VALUES and i + 1 < len(argv) and argv[i + 1].startswith("-") and argv[i + 1][1:2].isdigit():
            out.append(f"{a}={argv[i + 1]}")
            next(it, None)
        else:
            out.append(a)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every available sub-command.

    Returns
    -------
    argparse.ArgumentParser
        A :class:`OneLineParser` with the sub-commands' parsers.
    """
    parser = OneLineParser(
        prog="pileimg",
        description="Surface profiles of 2-D sand heaps, tail fits (Alonso & Herrmann 1996) and a lattice-gas heap simulator.",
        epilog="Run 'pileimg COMMAND --help' for a command's options and examples.",
    )
    parser.add_argument("--version", action="version", version=f"pileimg {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in _COMMANDS:
        importlib.import_module(f"pileimg.cli.{name}").register(sub)
    return parser


def add_common(parser: argparse.ArgumentParser) -> None:
    """Add the ``-q/-v`` options every sub-command has.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        A sub-command's parser.
    """
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    group.add_argument("-q", "--quiet", action="store_true", help="only errors; no progress bars")


def add_output_policy(parser: argparse.ArgumentParser, *, resume: bool = False) -> None:
    """Add ``--force`` (and ``--fresh`` where a run can be resumed) for commands writing a directory.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        A sub-command's parser.
    resume : bool
        The command can resume an interrupted run (adds ``--fresh``).
    """
    parser.add_argument("--force", action="store_true",
                        help="replace the outputs of another command's run in DIR (refused otherwise)")
    if resume:
        parser.add_argument("--fresh", action="store_true",
                            help="discard the checkpoint of an interrupted run in DIR and start again (without "
                                 "--resume or --fresh such a run is refused)")


class _OnceFilter(logging.Filter):
    """Lets each distinct warning through once: sub-runs (the budget's re-extractions) repeat them."""

    def __init__(self) -> None:
        super().__init__()
        self._seen: set[tuple[int, str]] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        key = (record.levelno, record.getMessage())
        if key in self._seen:
            return False
        self._seen.add(key)
        return True


def _configure_logging(args: argparse.Namespace) -> None:
    level = logging.WARNING
    if getattr(args, "quiet", False):
        level = logging.ERROR
    elif getattr(args, "verbose", 0) >= 2:
        level = logging.DEBUG
    elif getattr(args, "verbose", 0) == 1:
        level = logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("pileimg: %(message)s"))
    handler.addFilter(_OnceFilter())
    root = logging.getLogger("pileimg")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
    simlog = logging.getLogger("sim")
    simlog.handlers[:] = [handler]
    simlog.setLevel(level)
    simlog.propagate = False


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pileimg`` command.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit code: 0 done, 1 internal error, 2 bad input (one line on stderr), 130 interrupted.
    """
    parser = build_parser()
    args = parser.parse_args(_join_dash_values(list(sys.argv[1:] if argv is None else argv)))
    _configure_logging(args)
    try:
        return int(args.func(args) or EXIT_OK)
    except (PileimgError, SimError) as exc:  # sim is dependency-free: its errors are its own
        print(f"pileimg {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except MemoryError:
        print(f"pileimg {args.command}: error: out of memory; try a smaller size, fewer samples or --jobs 1", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"pileimg {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    except Exception as exc:  # never a traceback for the user; -vv shows it
        if getattr(args, "verbose", 0) >= 2:
            raise
        first = str(exc).splitlines()[0] if str(exc) else ""
        print(f"pileimg {args.command}: internal error: {type(exc).__name__}: {first} (rerun with -vv for details)", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        _stop_workers()


def _stop_workers() -> None:
    """End the frame workers a command started (not imported otherwise: the CLI starts light)."""
    parallel = sys.modules.get("pileimg._parallel")
    if parallel is not None:
        parallel.stop_workers()


def run() -> None:
    """Console-script wrapper: exit with :func:`main`'s code."""
    sys.exit(main())

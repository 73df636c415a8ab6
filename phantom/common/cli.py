"""Command-line plumbing shared by ``vein-factory`` and ``sdmnet``: sub-commands, ``--debug``, exit codes.

Every expected failure ends the same way, whatever the command: one line on stderr,
``PROG: error: WHAT`` naming the file, key or value and what is allowed, and exit code 2. The expected failures
are :class:`UserError` (bad input, worded where the input enters), :class:`OSError` (a missing or unreadable
file, an output path under a regular file, a full disk) and a bad command line (argparse). ``--debug`` shows the
traceback instead. An output folder (``--out``) that the failed command created itself is removed again, so a
refused command leaves nothing behind; commands that keep resumable work (``dataset``, ``train``) opt out. The
results folder of any other command is filled afresh on every run (:mod:`phantom.common.replace_out`).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import shutil
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from phantom.common.config import UserError
from phantom.common.files import OUT_KINDS, EmptyPathError, OutputPathError, check_output_path, empty_path_text
from phantom.common.replace_out import finish, recover, restore, set_aside

log = logging.getLogger("veinstereo")

EXIT_OK = 0
EXIT_USAGE = 2  # bad input of any kind: command line, files, configuration, disk
EXIT_INTERRUPTED = 130
# The signed 64-bit range: seeds and counts beyond it cannot reach numpy or torch.
INT_MAX = 2**63 - 1


class CommandParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``PROG: error: ...; see PROG --help``) and exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        """Print one line naming the problem and exit 2 (argparse prints the whole usage block)."""
        print(f"{self.prog}: error: {message}; see {self.prog} --help", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keeps the example block of the epilog as written and shows defaults.

    A help text that says its own default in words (``(default: all cores)``) keeps it, without argparse's
    ``(default: None)`` after it; a required option has no default to show, and neither has an option whose
    default is None or empty (not given: its help says what happens then, e.g. "override the preset's seed"), nor a
    flag (``--resume``: off unless given, as every flag).
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        quiet = action.required or action.default in (None, "", []) or action.nargs == 0
        if quiet or (action.help and "(default:" in action.help):
            return action.help
        return super()._get_help_string(action)


def int_range(low: int | None = None, high: int | None = INT_MAX) -> Callable[[str], int]:
    """An argparse ``type`` for integers in ``[low, high]``; anything else is refused naming the range.

    Args:
        low: the least allowed value (None: no bound below).
        high: the largest allowed value (default the signed 64-bit limit).

    Returns:
        a converter ``str -> int`` that raises ``argparse.ArgumentTypeError``.
    """
    allowed = _range_text(low, high)

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer; allowed: {allowed}") from None
        if (low is not None and value < low) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"{value} is out of range; allowed: {allowed}")
        return value

    convert.__name__ = "integer"
    return convert


def float_range(
    low: float | None = None, high: float | None = None, *, low_open: bool = False, high_open: bool = False
) -> Callable[[str], float]:
    """An argparse ``type`` for finite floats in a range (nan and inf are always refused).

    Args:
        low, high: the bounds (None: none on that side).
        low_open, high_open: exclude the bound itself.

    Returns:
        a converter ``str -> float`` that raises ``argparse.ArgumentTypeError``.
    """
    allowed = _range_text(low, high, low_open=low_open, high_open=high_open)

    def convert(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number; allowed: {allowed}") from None
        too_low = low is not None and (value <= low if low_open else value < low)
        too_high = high is not None and (value >= high if high_open else value > high)
        if not math.isfinite(value) or too_low or too_high:
            raise argparse.ArgumentTypeError(f"{value} is out of range; allowed: {allowed}")
        return value

    convert.__name__ = "number"
    return convert


def _range_text(low: float | None, high: float | None, *, low_open: bool = False, high_open: bool = False) -> str:
    parts = []
    if low is not None:
        parts.append(f"{'>' if low_open else '>='} {low}")
    if high is not None:
        parts.append(f"{'<' if high_open else '<='} {high}")
    return " and ".join(parts) if parts else "a finite number"


SUBCOMMANDS = "subcommands"  # the default of a parser with subcommands: what run_main names when none is given
PATH_ARGUMENTS = "path_arguments"  # the default of a command that lists its path arguments (dest: (shown, allowed))


def path_arguments(parser: argparse.ArgumentParser, **allowed: str) -> None:
    """Name, by ``dest``, the arguments of a command that are paths it reads (or a file it writes), each with what
    it takes (``path_arguments(parser, checkpoint="a checkpoint file or run folder")``): :func:`run_main` refuses
    an empty one in one line (:func:`empty_path_text`) before the command runs, where it would otherwise read the
    working folder and be named as something else (``.: is a folder, not a TOML file``, ``ckpt.pt: checkpoint not
    found``), or write nothing after the whole run."""
    marked = dict(parser.get_default(PATH_ARGUMENTS) or {})
    for dest, text in allowed.items():
        action = next((a for a in parser._actions if a.dest == dest), None)
        if action is None:
            raise ValueError(f"{parser.prog}: no argument with dest {dest!r}")
        marked[dest] = (action.option_strings[0] if action.option_strings else str(action.metavar or dest), text)
    parser.set_defaults(**{PATH_ARGUMENTS: marked})


def _check_paths(args: argparse.Namespace) -> None:
    """Refuse an empty value of the command's :func:`path_arguments` (one of a list too) and an empty ``--out``."""
    for dest, (shown, allowed) in (getattr(args, PATH_ARGUMENTS, None) or {}).items():
        value = getattr(args, dest, None)
        if value == "" or (isinstance(value, list | tuple) and "" in value):
            raise EmptyPathError(empty_path_text(shown, allowed))
    if getattr(args, "out", None) == "":  # a file output too: '' wrote nothing after the whole run
        kind = "a file path" if getattr(args, "out_kind", "folder") == "file" else "a folder path"
        raise OutputPathError(empty_path_text("--out", kind))


@dataclass(frozen=True)
class _Subcommands:
    """A parser's subcommands, as :func:`run_main` names them when none was given (not a path: ``_input_paths``
    skips it)."""

    prog: str
    metavar: str
    action: argparse._SubParsersAction

    def error(self) -> str:
        """The one line: the missing subcommand and the choices."""
        choices = ", ".join(self.action.choices)
        return f"{self.prog}: error: no {self.metavar} given; allowed: {choices}; see {self.prog} --help"


def add_subcommands(parser: argparse.ArgumentParser, title: str, metavar: str) -> argparse._SubParsersAction:
    """``parser.add_subparsers(title=..., metavar=...)`` whose absence on the command line (``sdmnet``,
    ``sdmnet experiment``, ``vein-factory bench``) is one error line naming the missing ``metavar`` and its choices,
    exit 2, rather than the help on stdout."""
    subparsers = parser.add_subparsers(title=title, metavar=metavar)
    parser.set_defaults(**{SUBCOMMANDS: _Subcommands(parser.prog, metavar, subparsers)})
    return subparsers


def add_command(
    subparsers: argparse._SubParsersAction,
    name: str,
    func: Callable[[argparse.Namespace], int | None],
    help: str,
    example: str,
    *,
    keeps_partial_output: bool = False,
    out_kind: str = "folder",
) -> argparse.ArgumentParser:
    """Add a subcommand whose ``--help`` ends with a real example and which runs ``func(args)``.

    ``keeps_partial_output``: the command's ``--out`` holds resumable work (finished samples, checkpoints),
    so a failure must not remove it. ``out_kind``: what its ``--out`` names, one of
    :data:`~phantom.common.files.OUT_KINDS` (checked before the command runs, :func:`check_output_path`).
    """
    if out_kind not in OUT_KINDS:
        raise ValueError(f"out_kind {out_kind!r}; allowed: {', '.join(OUT_KINDS)}")
    parser = subparsers.add_parser(
        name, help=help, description=help, epilog=f"example:\n  {example}", formatter_class=HelpFormatter
    )
    parser.set_defaults(func=func, keeps_partial_output=keeps_partial_output, out_kind=out_kind, command=parser.prog)
    # Also accepted after the subcommand; SUPPRESS keeps the top-level value when it is not given here.
    parser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    return parser


def error_text(exc: BaseException) -> str:
    """The one-line message of an expected failure (an OSError names its file and what went wrong)."""
    if isinstance(exc, OSError) and not isinstance(exc, UserError):
        where = exc.filename if exc.filename is not None else ""
        what = exc.strerror or str(exc)
        if exc.filename2 is not None:
            where = f"{where} -> {exc.filename2}"
        text = f"{where}: {what}" if where else what
        if exc.errno == 28:  # ENOSPC
            text += "; free some space and run the same command again"
        return text
    return " ".join(str(exc).split()) or type(exc).__name__


def _new_outputs(args: argparse.Namespace) -> list[Path]:
    """The ``--out`` path of a command if it does not exist yet (so a failed run may remove it again)."""
    out = getattr(args, "out", None)
    if not isinstance(out, str) or getattr(args, "keeps_partial_output", False):
        return []
    path = Path(out)
    try:
        return [] if path.exists() or path.is_symlink() else [path]
    except OSError:
        return []


@contextmanager
def _terminate_as_interrupt(active: bool) -> Iterator[None]:
    """While ``active``: SIGTERM and SIGHUP (a job scheduler's stop, a closed terminal) end the command as Ctrl-C
    does, so that a results folder set aside is put back; in this process only, not in workers it forks."""
    if not active:
        yield
        return
    pid = os.getpid()

    def interrupt(signum: int, frame: object) -> None:
        if os.getpid() != pid:  # a forked worker: die as the signal says
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
        raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _input_paths(args: argparse.Namespace) -> list[str | Path]:
    """The command's path-like arguments but ``--out``: what the run may read (:func:`set_aside` keeps those that
    exist)."""
    values = [v for key, v in vars(args).items() if key not in ("out", "func", "command")]
    flat = [v for value in values for v in (value if isinstance(value, list | tuple) else [value])]
    return [v for v in flat if isinstance(v, str | Path) and str(v)]


def _replaced_output(args: argparse.Namespace) -> Path | None:
    """The ``--out`` folder of a command without resumable work (:mod:`phantom.common.replace_out`), else None."""
    out = getattr(args, "out", None)
    if not isinstance(out, str) or not out or getattr(args, "keeps_partial_output", False):
        return None
    return Path(out) if getattr(args, "out_kind", "folder") == "folder" else None


def _remove_new_outputs(paths: list[Path]) -> None:
    for path in paths:
        try:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
        except OSError as exc:  # nothing more to do than say so
            log.warning("%s: could not remove the partial output (%s)", path, exc)


def run_main(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; returns the exit code.

    Bad input (:class:`UserError`, a bad command line), a missing or unreadable file or a full disk
    (:class:`OSError`) prints one line and returns 2; the traceback is shown only with ``--debug``. A new
    ``--out`` of a command without resumable work is removed again after such an error, after Ctrl-C and after
    any other exception (a bug: its traceback is kept), so that no half-written results folder is left.
    """
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad command line (2, one line already printed)
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    logging.basicConfig(
        level=logging.DEBUG if args.debug else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    if getattr(args, "func", None) is None:  # a group of commands without one of them (``sdmnet experiment``)
        missing = getattr(args, SUBCOMMANDS, None)
        if missing is None:
            parser.print_help(sys.stderr)
        else:
            print(missing.error(), file=sys.stderr)
        return EXIT_USAGE
    replaced = _replaced_output(args)  # a results folder: filled afresh, an earlier result set aside meanwhile
    command = getattr(args, "command", args.func.__name__)  # "sdmnet eval": what the folder's record names
    if replaced is not None:
        recover(replaced, command)  # before the new outputs are noted: a folder put back is not new
    new_outputs = _new_outputs(args)
    aside = None
    try:
        with _terminate_as_interrupt(replaced is not None):
            _check_paths(args)
            if isinstance(getattr(args, "out", None), str) and args.out:
                check_output_path(args.out, kind=getattr(args, "out_kind", "folder"))
            aside = set_aside(replaced, command, _input_paths(args)) if replaced else None
            code = args.func(args)
    except (KeyboardInterrupt, Exception) as exc:
        _remove_new_outputs(new_outputs)
        if aside is not None:
            restore(aside)
        if isinstance(exc, KeyboardInterrupt):
            print(f"{parser.prog}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        if not isinstance(exc, UserError | OSError) or args.debug:
            raise
        print(f"{parser.prog}: error: {error_text(exc)}", file=sys.stderr)
        return EXIT_USAGE
    if aside is not None:  # the new result is complete: its record first, then the earlier result goes
        finish(aside, command)
    return int(code or 0)


SEED = int_range(0, INT_MAX)
"""The argparse ``type`` of every ``--seed``: an integer in [0, 2**63 - 1]."""

"""The `hsvs` command: `simulate` a scenario, print its `metrics`, draw its `diagram`,
read its `margins`, `sweep` a field over values and seeds, draw up the error `budget`
of its wind and uncertainty sources, find the design `envelope` that meets a
requirement, and `track` recorded footage with the simulation's estimator (poses.csv,
MAVLink out). (The paper reproduction
is `analysis/reproduce.py` in the repository, which `make reproduce` runs.)

This module parses the arguments and dispatches; each subcommand lives in
`hsvs_drake.commands` (`simulate`, `studies`, `margins`, `track`), which defines its arguments
beside the code that reads them. Bad input (a scenario file, an argument) gives one line
on stderr naming what is wrong and what is allowed, and exit code 2; no traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
import unicodedata

from hsvs_drake.commands.common import (
    EXIT_BAD_INPUT,
    EXIT_RUN_FAILED,
    check_path_arguments,
    check_text_arguments,
)
from hsvs_drake.commands.envelope import add_envelope_parser
from hsvs_drake.commands.margins import add_margins_parser
from hsvs_drake.commands.simulate import add_diagram_parser, add_metrics_parser, add_simulate_parser
from hsvs_drake.commands.studies import add_budget_parser, add_sweep_parser
from hsvs_drake.commands.track import add_track_parser
from hsvs_drake.config import ConfigError
from hsvs_drake.config.rules import short

__all__ = ["EXIT_BAD_INPUT", "EXIT_RUN_FAILED", "main", "make_parser"]

# The subcommands, in the order `hsvs --help` lists them: each registers its parser.
SUBCOMMANDS = (
    add_simulate_parser,
    add_diagram_parser,
    add_sweep_parser,
    add_budget_parser,
    add_margins_parser,
    add_envelope_parser,
    add_track_parser,
    add_metrics_parser,
)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        # no abbreviated options: `--see 1 --seeds 2` would be `--seeds` twice, unseen
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:
        """A bad argument: one line on stderr (not usage + message) and exit 2."""
        _say(f"hsvs: {message} (see 'hsvs --help')")  # a name that is not Unicode, escaped
        self.exit(EXIT_BAD_INPUT)

    def parse_known_args(self, args=None, namespace=None):
        # argparse keeps the last of a repeated option silently (`--rates 350 --rates 120`
        # ran 120 Hz alone): an option that takes one value is refused when given twice.
        given = sys.argv[1:] if args is None else list(args)
        for action in self._actions:
            if not action.option_strings or isinstance(
                action, (argparse._AppendAction, argparse._HelpAction)
            ):
                continue
            times = sum(
                a in action.option_strings or a.split("=", 1)[0] in action.option_strings for a in given
            )
            if times > 1:
                self.error(f"{action.option_strings[-1]} given {times} times: give it once")
        return super().parse_known_args(args, namespace)


def make_parser() -> argparse.ArgumentParser:
    """The `hsvs` argument parser, one subparser per command.

    Returns
    -------
    argparse.ArgumentParser
        Its subcommands set ``func``, the function that runs them.
    """
    ap = _Parser(prog="hsvs", description="High-speed visual servoing of quadrotors, in Drake.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add_parser in SUBCOMMANDS:
        add_parser(sub)
    return ap


def _print_names_as_given() -> None:
    """Let the process's stdout print a file name that is not UTF-8 (Python holds its
    bytes as lone surrogates, from the command line) as the bytes it was given, under any
    encoding. A stream put in its place (a test's capture) is left as it is."""
    if sys.stdout is sys.__stdout__:
        try:
            sys.stdout.reconfigure(errors="surrogateescape")
        except (AttributeError, ValueError):  # not a text stream that can say so
            pass


def _say(message: str) -> None:
    """One line on stderr: a line break or another control character in a name shown
    escaped (\\n, \\x1b), a name that is not Unicode escaped (\\udcff)."""
    line = "".join(repr(c)[1:-1] if unicodedata.category(c) == "Cc" else c for c in message)
    print(line.encode("utf-8", "backslashreplace").decode("utf-8"), file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run the `hsvs` command line: parse the arguments and run the chosen subcommand.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code: the subcommand's (0 on success), 2 for bad input (reported in one line on
        stderr, as is a file that cannot be used), 130 if interrupted. A bad argument exits through argparse with code 2.
    """
    _print_names_as_given()
    args = make_parser().parse_args(argv)
    try:
        check_path_arguments(args)
        check_text_arguments(args)
        return args.func(args)
    except ConfigError as e:
        _say(f"hsvs: {e}")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        _say("hsvs: interrupted")
        return 130
    except BrokenPipeError:
        # `hsvs ... | head`: the reader left; say nothing more (Python's documented recipe).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as e:
        # A file the checks did not foresee (each command checks its own first): one line.
        where = f"{short(str(e.filename), 100)}: " if e.filename else ""
        _say(f"hsvs: {where}{e.strerror or type(e).__name__}")
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())

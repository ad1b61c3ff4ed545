"""Errors as a user of the command-line tools reads them.

Every ``kisa-*`` command (and the study recipe) is a draccus config plus a function, wrapped by
:func:`command`. A bad input the user can fix -- a flag that does not parse, an output folder that
exists, a camera the dataset does not have, a checkpoint that does not fit -- is raised as a
:class:`UserError` (the library's own error types derive from it) and printed as ONE line,
``<prog>: error: <what is wrong and how to fix it>``, with a non-zero exit status and no traceback.
Anything else is a bug and keeps its traceback. ``--debug`` (any command) or ``KISA_DEBUG=1`` shows
the traceback of a user error too.

This module must stay cheap to import: the error types are defined here so that any module can
raise them without pulling in LeRobot or torch.
"""

from __future__ import annotations

import functools
import inspect
import os
import sys
import typing
from collections.abc import Callable, Sequence
from typing import Any

DEBUG_ENV = "KISA_DEBUG"
DEBUG_FLAG = "--debug"
EXIT_USER_ERROR = 1
EXIT_USAGE = 2  # argparse's status for a command line that does not parse
EXIT_INTERRUPTED = 130


class UserError(Exception):
    """Bad input that the user can fix; the message names the problem and the fix."""


class ConfigError(UserError, ValueError):
    """A flag value (or a combination of flags) that cannot work."""


class OutputExistsError(UserError, FileExistsError):
    """The output folder exists and the command would not silently replace or mix into it."""


class UsageError(UserError):
    """The command line does not parse (unknown flag, a value of the wrong type)."""


def one_line(message: str) -> str:
    """``message`` with every run of whitespace (newlines included) collapsed to one space."""
    return " ".join(str(message).split())


def debug_enabled(argv: Sequence[str]) -> tuple[bool, list[str]]:
    """(whether tracebacks were asked for, ``argv`` without the ``--debug`` flag)."""
    on = os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no")
    rest = []
    for arg in argv:
        if arg == DEBUG_FLAG:
            on = True
        elif arg.startswith(DEBUG_FLAG + "="):
            on = arg.split("=", 1)[1].strip().lower() not in ("0", "false", "no")
        else:
            rest.append(arg)
    return on, rest


def describe(error: BaseException) -> str | None:
    """The one-line message for a user error, or None when ``error`` is not one (a bug)."""
    if isinstance(error, UserError):
        return one_line(str(error))
    if isinstance(error, OSError) and error.filename is not None:  # a path the user gave
        what = error.strerror or type(error).__name__
        return one_line(f"{what}: {error.filename}; check the path and its permissions")
    return None


def parse_config(config_class: type, args: Sequence[str], prog: str):
    """``draccus.parse`` whose failures are :class:`UsageError` (or the config's own user error).

    The flags apply on top of ``config_class()``: its defaults go in as a config file. Parsed alone,
    a flag of a nested group (``--loss.alpha=0.5``) would rebuild that group from its class's
    defaults (draccus ignores a field's ``default_factory``), silently dropping the command's own
    settings of the group's other fields.
    """
    import argparse
    import tempfile
    from pathlib import Path

    import draccus
    from draccus.utils import DecodingError, DraccusException

    hint = f"`{prog} --help` lists the flags"
    try:
        with tempfile.TemporaryDirectory() as tmp:
            defaults = Path(tmp) / "defaults.yaml"
            with open(defaults, "w") as fh:
                draccus.dump(config_class(), fh)
            return draccus.parse(
                config_class, config_path=defaults, args=list(args), prog=prog, exit_on_error=False
            )
    except DecodingError as e:
        path = ".".join(str(p) for p in e.key_path)
        raise UsageError(f"--{path}: {e.message}; {hint}") from e
    except DraccusException as e:
        cause = e.__cause__
        if isinstance(cause, UserError):  # raised by a config's __post_init__
            raise cause from e
        if cause is not None:  # a config's __post_init__ refused the combination
            raise UsageError(f"{cause}; {hint}") from e
        raise UsageError(f"{e}; {hint}") from e
    except argparse.ArgumentError as e:
        raise UsageError(f"{e}; {hint}") from e


def _config_class(fn: Callable) -> type:
    """The annotated type of ``fn``'s first parameter, as ``draccus.wrap`` reads it."""
    first = next(iter(inspect.signature(fn).parameters))
    return typing.get_type_hints(fn)[first]


def command(prog: str) -> Callable[[Callable[[Any], Any]], Callable[..., Any]]:
    """Decorator turning ``fn(cfg: SomeConfig)`` into a console-script ``main(argv=None)``.

    ``main`` parses ``argv`` (default ``sys.argv[1:]``) into the config with draccus and calls ``fn``;
    a user error exits with status 1 (2 for a command line that does not parse)
    after printing ``<prog>: error: <message>`` on stderr.
    """

    def decorate(fn: Callable[[Any], Any]) -> Callable[..., Any]:
        config_class = _config_class(fn)

        @functools.wraps(fn)
        def main(argv: Sequence[str] | None = None) -> None:
            debug, args = debug_enabled(sys.argv[1:] if argv is None else argv)
            try:
                cfg = parse_config(config_class, args, prog)
                fn(cfg)  # console scripts exit with main()'s return value: return nothing
            except KeyboardInterrupt:
                if debug:
                    raise
                print(f"{prog}: interrupted", file=sys.stderr)
                raise SystemExit(EXIT_INTERRUPTED) from None
            except Exception as e:
                message = describe(e)
                if message is None or debug:
                    raise
                usage = isinstance(e, UsageError)
                hint = "" if usage else f" [traceback: {DEBUG_FLAG} or {DEBUG_ENV}=1]"
                print(f"{prog}: error: {message}{hint}", file=sys.stderr)
                raise SystemExit(EXIT_USAGE if usage else EXIT_USER_ERROR) from None

        main.config_class = config_class
        return main

    return decorate

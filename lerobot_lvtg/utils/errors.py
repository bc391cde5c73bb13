"""How every `lvtg-*` command refuses bad input: one line naming the problem, and exit status 2.

A command raises `UsageError` (or a subclass: `DataImportError`, `CalibrationError`, ...) with a message that
names the option, file, key or folder at fault. `run_command` wraps a command's entry point and turns what
reaches it into the last line of the output:

* a `UsageError` anywhere in the exception chain, and an option that draccus could not parse or that a
  config's `__post_init__` rejected (its `TypeError` / `ValueError` is the reason, not draccus' "Couldn't
  instantiate class ..."): `<command>: error: <reason>` and exit status 2;
* Ctrl-C: `<command>: interrupted` and exit status 130;
* anything else (a bug, a failing device): `<command>: error: <type>: <message>` and exit status 1.

With `LVTG_DEBUG=1` in the environment, or `--debug` on the command line (removed before the arguments
are parsed), the traceback is printed first; the last line is the same.

```python
from lerobot_lvtg.utils.errors import UsageError, command


@command("lvtg-something")
def main():
    ...  # raise UsageError("`--frames`: folder captures/ holds no PNG files")
```
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import traceback
from collections.abc import Callable, Iterator
from typing import Any

DEBUG_ENV = "LVTG_DEBUG"
DEBUG_FLAG = "--debug"
USAGE_EXIT_CODE = 2
ERROR_EXIT_CODE = 1
INTERRUPT_EXIT_CODE = 130


class UsageError(ValueError):
    """Input the user can correct: a bad option value, a missing or unreadable file, a wrong folder.

    The message names the option, file, key or folder concerned and says what is wrong with it. A subclass of
    `ValueError`, so that draccus reports one raised in a config's `__post_init__` as a parsing error.
    """


class OutputExistsError(UsageError, FileExistsError):
    """An output file or folder exists and the command will not replace it."""


class InputNotFoundError(UsageError, FileNotFoundError):
    """An input file or folder given by the user does not exist."""


class NotWritableError(UsageError, PermissionError):
    """An output folder given by the user cannot be written to."""


def debug_enabled() -> bool:
    """Whether tracebacks are shown (`LVTG_DEBUG` set to anything but "", "0", "false", "no")."""
    return os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no")


def _chain(exc: BaseException) -> Iterator[BaseException]:
    """`exc`, then its causes / contexts, outermost first (each exception once)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        yield exc
        exc = exc.__cause__ if exc.__cause__ is not None else exc.__context__


def _is_draccus_error(exc: BaseException) -> bool:
    try:
        from draccus.utils import ParsingError
    except ImportError:  # pragma: no cover - draccus comes with LeRobot
        return False
    return isinstance(exc, ParsingError)


def one_line(text: str) -> str:
    """`text` on one line (line breaks and runs of spaces become single spaces)."""
    return " ".join(str(text).split())


def usage_reason(exc: BaseException) -> str | None:
    """The user-facing reason when `exc` is a usage error (see the module docstring), else None."""
    chain = list(_chain(exc))
    for e in chain:
        if isinstance(e, UsageError):
            return one_line(str(e))
    if not _is_draccus_error(chain[0]):
        return None
    # draccus wraps the config's own error ("Couldn't instantiate class X"): the innermost error is the reason,
    # unless draccus itself failed to decode a value ("`n`: Couldn't parse 'abc' into an int" names the field
    # where the `int('abc')` error below it does not).
    for depth in range(len(chain) - 1, -1, -1):
        e = chain[depth]
        if _is_draccus_error(e) or not isinstance(e, (TypeError, ValueError)) or not str(e):
            continue
        wrapper = chain[depth - 1] if depth else None
        if wrapper is not None and getattr(wrapper, "key_path", None):
            return one_line(str(wrapper))
        return one_line(f"{type(e).__name__}: {e}" if type(e) is TypeError else str(e))
    return one_line(str(chain[-1]) or str(chain[0]))


def error_line(command: str, exc: BaseException) -> tuple[str, int]:
    """The last line printed for `exc` and the exit status."""
    if isinstance(exc, KeyboardInterrupt):
        return f"{command}: interrupted", INTERRUPT_EXIT_CODE
    reason = usage_reason(exc)
    if reason is not None:
        return f"{command}: error: {reason}", USAGE_EXIT_CODE
    hint = "" if debug_enabled() else f" (set {DEBUG_ENV}=1 for the traceback)"
    return f"{command}: error: {type(exc).__name__}: {one_line(str(exc))}{hint}", ERROR_EXIT_CODE


def _never_raised_error() -> type[Exception]:
    class _NeverRaisedError(Exception):
        """Stands in for an exception type in an `except` clause so that the clause never matches."""

    return _NeverRaisedError


@contextlib.contextmanager
def _draccus_errors_propagate() -> Iterator[None]:
    """Let a draccus `DecodingError` reach `run_command` instead of LeRobot's `parser.wrap` handler.

    `parser.wrap` prints such an error with draccus' wording and exits with status 1; this hides its
    `except DecodingError` clause (the name is looked up when an exception is raised) for the duration.
    """
    try:
        import lerobot.configs.parser as lerobot_parser
    except ImportError:  # pragma: no cover - LeRobot is a dependency
        yield
        return

    saved = getattr(lerobot_parser, "DecodingError", None)
    if saved is None:
        yield
        return
    lerobot_parser.DecodingError = _never_raised_error()
    try:
        yield
    finally:
        lerobot_parser.DecodingError = saved


def _strip_debug_flag() -> bool:
    """Remove `--debug` from `sys.argv`; returns whether it was there."""
    if DEBUG_FLAG not in sys.argv[1:]:
        return False
    sys.argv = [sys.argv[0], *(a for a in sys.argv[1:] if a != DEBUG_FLAG)]
    return True


def call_command(fn: Callable[[], Any], command: str) -> int:
    """Run `fn()` as the command `command` and return its exit status (printing the refusal, if any).

    `fn` returns None (success) or an int exit status; `SystemExit` (argparse's usage errors, `--help`)
    passes through unchanged. `--debug` sets `LVTG_DEBUG=1` for the duration of the call (so processes the
    command starts see it too).
    """
    saved_env = os.environ.get(DEBUG_ENV)
    if _strip_debug_flag():
        os.environ[DEBUG_ENV] = "1"
    try:
        try:
            with _draccus_errors_propagate():
                result = fn()
        except SystemExit:
            raise
        except BaseException as exc:  # noqa: BLE001 - every failure ends in one line
            line, code = error_line(command, exc)
            if debug_enabled():
                traceback.print_exception(exc)
            sys.stdout.flush()
            print(line, file=sys.stderr, flush=True)
            return code
    finally:
        if saved_env is None:
            os.environ.pop(DEBUG_ENV, None)
        else:
            os.environ[DEBUG_ENV] = saved_env
    return result if isinstance(result, int) and not isinstance(result, bool) else 0


def run_command(fn: Callable[[], Any], command: str | None = None) -> None:
    """Run `fn()` as a console command and exit with its status (`call_command`)."""
    name = command or os.path.basename(sys.argv[0]) or getattr(fn, "__name__", "lvtg")
    sys.exit(call_command(fn, name))


def command(name: str) -> Callable[[Callable[[], Any]], Callable[[], None]]:
    """Decorator of a console entry point: `@command("lvtg-inspect") def main(): ...`.

    The decorated function returns None when the command succeeds and raises `SystemExit` with the exit
    status otherwise (after printing the one-line reason), so it works as a `[project.scripts]` entry point,
    under `if __name__ == "__main__": main()`, and when called from Python on success. `.run()` on it returns
    the exit status instead of raising.
    """

    def decorate(fn: Callable[[], Any]) -> Callable[[], None]:
        @functools.wraps(fn)
        def entry_point() -> None:
            code = call_command(fn, name)
            if code:
                raise SystemExit(code)

        entry_point.run = lambda: call_command(fn, name)  # type: ignore[attr-defined]
        entry_point.command_name = name  # type: ignore[attr-defined]
        return entry_point

    return decorate


def _raised_in_lvtg(exc: BaseException) -> bool:
    """Whether some exception of the chain was raised from code of this package."""
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for e in _chain(exc):
        tb = e.__traceback__
        while tb is not None:
            if os.path.abspath(tb.tb_frame.f_code.co_filename).startswith(package + os.sep):
                return True
            tb = tb.tb_next
    return False


def install_lerobot_cli_excepthook() -> bool:
    """In a stock LeRobot command (`lerobot-train`, ...), report this plugin's argument errors like `lvtg-*`.

    `lerobot-train --policy.type=act_lvtg --policy.tactile_mode=rawr` raises the config's `ValueError` inside
    draccus, which LeRobot does not catch: the traceback ends in draccus' "Couldn't instantiate class ...".
    This hook, for such an uncaught usage error raised from this package's code (a config's
    `__post_init__`), prints `<command>: error: <reason>` as the last line (the traceback first only with
    `LVTG_DEBUG=1`) and exits with status 2. Every other exception goes to the previous hook unchanged.
    Installed only when the program is a LeRobot console command (`lerobot-*`, `lerobot_*.py`); returns
    whether it was installed.
    """
    name = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    if not name.startswith(("lerobot-", "lerobot_")) or getattr(sys.excepthook, "lvtg_hook", False):
        return False
    try:
        import lerobot.configs.parser as lerobot_parser
        from draccus.utils import DecodingError
    except ImportError:  # pragma: no cover - LeRobot is a dependency
        return False
    previous = sys.excepthook
    # `parser.wrap` catches draccus' DecodingError (which wraps a config's error in a Union field such as
    # `policy`) and exits with its own message: let it reach the hook, which words LeRobot's errors as before.
    lerobot_parser.DecodingError = _never_raised_error()

    def hook(exc_type, exc, tb):
        reason = usage_reason(exc) if isinstance(exc, Exception) else None
        if reason is not None and _raised_in_lvtg(exc):
            if debug_enabled():
                previous(exc_type, exc, tb)
            line, code = f"{os.path.splitext(name)[0]}: error: {reason}", USAGE_EXIT_CODE
        elif isinstance(exc, DecodingError):
            line, code = f"error: {exc}", 1  # what `parser.wrap` prints for it
        else:
            previous(exc_type, exc, tb)
            return
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        print(line, file=sys.stderr, flush=True)
        os._exit(code)  # an uncaught exception would exit with 1; this happens while parsing, before any work

    hook.lvtg_hook = True  # type: ignore[attr-defined]
    sys.excepthook = hook
    return True

"""The one error boundary of the command lines (``langauto`` and ``bevdriver``).

A mistake in the command line is a :class:`UsageError` (exit 2), bad input (a file that is not what
it should be, a value out of range) an :class:`InputError`, ``ValueError``, ``OSError`` or one of
the scenario and town errors (exit 1); :func:`reported` turns each into one ``error: ...`` line on
stderr, with the traceback only when asked (``--debug``).
"""

from __future__ import annotations

import re
import sys


class UsageError(Exception):
    """The command line is wrong (exit 2)."""


class InputError(Exception):
    """An input file or value is wrong (exit 1)."""


def one_line(text: str) -> str:
    lines = [ln.strip() for ln in str(text).splitlines() if ln.strip()]
    if any(ln.startswith("Original Traceback") for ln in lines):  # torch's DataLoader re-raises a worker's error
        starts = [k for k, ln in enumerate(lines) if re.match(r"[A-Za-z_.]+(Error|Exception): ", ln)]
        lines = lines[starts[-1]:] if starts else lines[-1:]  # with its traceback: keep the error itself
    return "; ".join(lines) or "(no message)"


def guarded(body, argv: list[str] | None = None) -> int:
    """``reported(lambda: body(argv))`` for another tool's entry point (``bevdriver``): ``--debug`` anywhere in
    argv asks for tracebacks and is taken out before ``body`` parses the rest."""
    argv = list(sys.argv[1:] if argv is None else argv)
    return reported(lambda: body([a for a in argv if a != "--debug"]), "--debug" in argv)


def reported(command, debug: bool = False) -> int:
    """Run ``command()`` (returns the exit code); whatever it raises ends in one ``error:`` line on stderr:
    exit 2 for usage, 1 for input (files, values) and for our own bugs (with --debug: the traceback too)."""
    import traceback

    from sumo_scenarios.scenario import ScenarioError
    from towns import BuildError

    try:
        return command()
    except UsageError as exc:
        if debug:
            traceback.print_exc()
        print(f"error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except (ScenarioError, BuildError, InputError, ValueError, OSError, RuntimeError) as exc:
        if debug:
            traceback.print_exc()
        text = str(exc) if isinstance(exc, (ScenarioError, BuildError, InputError, ValueError)) else \
            f"{type(exc).__name__}: {exc}"
        print(f"error: {one_line(text)}", file=sys.stderr)
        return 1
    except Exception as exc:  # a bug on our side: still one line unless asked for the traceback
        if debug:
            traceback.print_exc()
        print(f"error: internal error ({type(exc).__name__}: {one_line(exc)}); run with --debug for the "
              "traceback", file=sys.stderr)
        return 1

"""The recipe scripts' one error policy and argument types.

A user error (an unknown env id, a number out of range, a missing or corrupt model file, an
output that would be overwritten) is a :class:`UsageError`: :func:`run` prints it as ONE line,
``<script>: error: <argument or file>: expected <what>, got <value>``, on stderr and returns
exit code 2, without a traceback unless ``--debug`` is on the command line. argparse's own
errors take the same form (:class:`Parser`). Anything else is a bug and keeps its traceback.
Every check runs at parse time, before any work starts or any file is written.
"""

from __future__ import annotations

import argparse
import math
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

USAGE_EXIT = 2


class UsageError(Exception):
    """A user error: ``what`` (argument or file), what was ``expected``, what was ``got``."""

    def __init__(self, what: str, expected: str, got: Any, detail: str = "") -> None:
        got_text = repr(got) if isinstance(got, str) else str(got)
        message = f"{what}: expected {expected}, got {got_text}"
        super().__init__(message + (f" ({detail})" if detail else ""))


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage block), raised as :class:`UsageError`."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)
        self.add_argument("--debug", action="store_true",
                          help="show the traceback of an error")

    def error(self, message: str) -> None:  # type: ignore[override]
        raise _ArgparseError(message)


class _ArgparseError(Exception):
    pass


def run(main: Callable[[list[str] | None], int], argv: list[str] | None, prog: str) -> int:
    """``main(argv)`` under the error policy (see the module docstring)."""
    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args
    try:
        return main(argv)
    except (UsageError, _ArgparseError) as exc:
        if debug:
            raise
        text = " ".join(str(exc).split())  # one line, whatever the message held
        print(f"{prog}: error: {text}", file=sys.stderr, flush=True)
        return USAGE_EXIT


# ------------------------------------------------------------------ argument types
def _number(kind: type, text: str) -> Any:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def int_at_least(low: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        value = _number(int, text)
        if value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}")
        return value

    parse.__name__ = f"int>={low}"
    return parse


def finite_float(text: str) -> float:
    return _number(float, text)


def positive_float(text: str) -> float:
    value = _number(float, text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def residual_scale(text: str) -> float | dict[str, float]:
    """``0.1`` (every actuator) or ``wrist_pos=0.03,wrist_rot=0.1,fingers=0.4`` (per group)."""
    if "=" not in text:
        return positive_float(text)
    groups = ("wrist_pos", "wrist_rot", "fingers")
    out = {}
    for item in text.split(","):
        key, _, value = item.partition("=")
        if key.strip() not in groups:
            raise argparse.ArgumentTypeError(
                f"expected a number or {'=S,'.join(groups)}=S, got {text!r}")
        out[key.strip()] = positive_float(value)
    if set(out) != set(groups):
        raise argparse.ArgumentTypeError(f"expected all of {', '.join(groups)}, got {text!r}")
    return out


def env_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with VALUE a Python literal (``frame0_fraction=0.5``), for CoreConfig."""
    import ast

    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        raise argparse.ArgumentTypeError(f"expected a literal value for {key}, got {value!r}"
                                         ) from None


# ------------------------------------------------------------------ shared checks
def check_env_id(env_id: str, what: str = "--env") -> dict[str, Any]:
    """The registry entry of ``env_id``, or a UsageError with the closest ids."""
    import difflib

    from v2p_envs.envs.registration import env_table

    table = env_table()
    if env_id not in table:
        close = difflib.get_close_matches(env_id, table, n=2, cutoff=0.8)
        hint = ("did you mean " + " or ".join(close)) if close else (
            "V2P/<Task>-<Hand>-v0 or V2P/Imitate-<Hand>-v0")
        raise UsageError(what, "a registered id such as V2P/PlaceOrange-XHand-v0", env_id, hint)
    return table[env_id]


def check_model_zip(path: Path, what: str) -> Path:
    """``path`` is a complete SB3 archive (a zip with ``data`` and ``policy.pth``, CRCs
    intact); else a UsageError naming it. Reads the file, loads nothing."""
    if not path.is_file():
        raise UsageError(what, "an SB3 model .zip (or a run folder holding model.zip)",
                         str(path), "no such file")
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise UsageError(what, "an SB3 model .zip", str(path),
                         f"not a readable zip archive, truncated or corrupt: {exc}") from None
    missing = {"data", "policy.pth"} - names
    if bad is not None or missing:
        detail = (f"corrupt member {bad}" if bad is not None
                  else f"no {', '.join(sorted(missing))} in the archive")
        raise UsageError(what, "an SB3 model .zip", str(path), detail)
    return path


def check_creatable_dir(path: Path, what: str) -> Path:
    """``path`` is a folder, or can be created (its nearest existing parent is a folder)."""
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise UsageError(what, "a folder or a path that can be created", str(path),
                         f"{probe} is a file")
    return path

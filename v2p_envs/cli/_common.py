"""What every ``v2p`` subcommand shares: argument types, name parsing, tables, the error policy.

Contract:

* **Validation before work.** Every argument is checked when it is parsed: numbers by the range
  types (:func:`positive_float`, :func:`positive_int`, ...), hand/task/variant/env names by
  :func:`hand_arg`, :func:`task_arg`, :func:`variant_arg`, :func:`env_id_arg` (each accepts
  ``all`` where the command does; :func:`expand` turns it into every name), output paths by
  :func:`output_dir` / :func:`output_file`. A command then checks its input files and
  :func:`refuse_existing` its output files before it writes anything.
* **One error policy** (:func:`run`): a user error prints one line
  ``v2p <cmd>: error: <what>: expected <x>, got <y>`` on stderr and exits 2, with no traceback
  unless ``--debug``. User errors are :class:`UserError`, argument errors, demo validation
  errors, missing/unreadable input files (``FileNotFoundError``, ``PermissionError``, zip and
  pickle errors) and the ``ValueError``s that ``v2p_envs`` raises itself when it validates
  input. Anything else (a ``ValueError`` from inside numpy, an ``IndexError``, ...) is a bug
  and keeps its traceback.
* **Overwriting.** Commands that write named result files (``retarget``, ``replay --out`` /
  ``--video``, ``bench --out``) refuse an existing file unless ``--force``; commands that
  regenerate a data folder in place (``render``, ``demo``, ``synth``, ``refine``, ``build``)
  overwrite it, as their help says.

Nothing here imports mujoco or torch; name lookups import the light registries on first use.
"""

from __future__ import annotations

import argparse
import math
import os
import pickle
import sys
import traceback
import zipfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

PACKAGE_DIR = Path(__file__).resolve().parents[1]  # v2p_envs/


class UserError(Exception):
    """A mistake in the user's input: ``<what>: expected <expected>, got <got>``."""

    def __init__(self, what: str, expected: str, got: str) -> None:
        super().__init__(f"{what}: expected {expected}, got {got}")

    @classmethod
    def at(cls, where: str | os.PathLike, exc: BaseException) -> UserError:
        """``exc`` (a library validation error, already "<field>: expected .., got ..")
        prefixed with the file or argument it came from."""
        err = cls.__new__(cls)
        Exception.__init__(err, f"{where}: {one_line(str(exc))}")
        return err


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``v2p <cmd>: error: ...``), exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")


def one_line(text: str) -> str:
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def add_command(sub: Any, name: str, func: Callable[[argparse.Namespace], int], help: str,
                group: str = "") -> Parser:
    """A subcommand parser (``v2p [group] name``) with ``--debug`` and the defaults
    :func:`run` needs."""
    debug = argparse.ArgumentParser(add_help=False)
    debug.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the full traceback of an error")
    p = sub.add_parser(name, help=help, description=help, parents=[debug])
    p.set_defaults(func=func, cmd=f"{group} {name}".strip())
    return p


# --------------------------------------------------------------------------- argument types


def _type_error(expected: str, got: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(f"expected {expected}, got {got!r}")


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _type_error("a number", text) from None
    if not math.isfinite(value):
        raise _type_error("a finite number", text)
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = finite_float(text)
    if value <= 0:
        raise _type_error("a finite number > 0", text)
    return value


def nonnegative_float(text: str) -> float:
    value = finite_float(text)
    if value < 0:
        raise _type_error("a finite number >= 0", text)
    return value


def float_in(lo: float, hi: float) -> Callable[[str], float]:
    """A finite number in ``(lo, hi]``."""

    def parse(text: str) -> float:
        value = finite_float(text)
        if not lo < value <= hi:
            raise _type_error(f"a finite number in ({lo:g}, {hi:g}]", text)
        return value

    parse.__name__ = "number"
    return parse


def _int(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise _type_error(f"an integer >= {minimum}", text) from None
    if value < minimum:
        raise _type_error(f"an integer >= {minimum}", text)
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    return _int(text, 1)


def nonnegative_int(text: str) -> int:
    return _int(text, 0)


def _nearest_existing(path: Path) -> Path:
    parent = path.absolute()
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def output_dir(text: str) -> Path:
    """A folder that exists or can be created (nothing is created while parsing)."""
    path = Path(text).expanduser()
    if path.exists() and not path.is_dir():
        raise _type_error("a folder or a path that can be created, not an existing file", text)
    base = _nearest_existing(path)
    if not base.is_dir():
        raise _type_error(f"a folder path, not one under the file {base}", text)
    if not os.access(base, os.W_OK | os.X_OK):
        raise _type_error(f"a writable location ({base} is not writable)", text)
    return path


def output_file(text: str) -> Path:
    """A file path whose folder exists or can be created; an existing folder is refused."""
    path = Path(text).expanduser()
    if path.is_dir():
        raise _type_error("a file path, not an existing folder", text)
    output_dir(str(path.parent) if str(path.parent) else ".")
    return path


def existing_dir(text: str) -> Path:
    path = Path(text).expanduser()
    if not path.is_dir():
        raise _type_error("an existing folder", text)
    return path


def refuse_existing(paths: Iterable[Path], force: bool) -> None:
    """Raise a :class:`UserError` naming the first existing path, unless ``force``."""
    if force:
        return
    for path in paths:
        if path.exists():
            raise UserError(f"output file {path}", "a path that does not exist yet (pass "
                            "--force to overwrite it)", "an existing file")


# --------------------------------------------------------------------------- names


def _name_arg(kind: str, known: Callable[[], Sequence[str]], canon: Callable[[str], str],
              allow_all: bool) -> Callable[[str], str]:
    def parse(text: str) -> str:
        if allow_all and text == "all":
            return text
        try:
            return canon(text)
        except ValueError:
            extra = " or 'all'" if allow_all else ""
            raise _type_error(f"a {kind} name: one of {', '.join(known())}{extra}",
                              text) from None

    parse.__name__ = kind
    return parse


def hand_arg(allow_all: bool = True) -> Callable[[str], str]:
    """A hand key or env name (``xhand``, ``XHand``) -> its key; ``all`` kept if allowed."""

    def known() -> Sequence[str]:
        from ..hands import HAND_NAMES

        return HAND_NAMES

    def canon(text: str) -> str:
        from ..references import hand_key

        return hand_key(text)

    return _name_arg("hand", known, canon, allow_all)


def task_arg(allow_all: bool = True) -> Callable[[str], str]:
    """A task key or env name (``place_orange``, ``PlaceOrange``) -> its key."""

    def known() -> Sequence[str]:
        from ..tasks import TASK_NAMES

        return TASK_NAMES

    def canon(text: str) -> str:
        from ..tasks import get_task

        return get_task(text).name

    return _name_arg("task", known, canon, allow_all)


def variant_arg(extra: Sequence[str] = (), allow_npz: bool = False) -> Callable[[str], str]:
    """A reference variant (:data:`v2p_envs.references.VARIANTS`, plus ``extra``), or with
    ``allow_npz`` the path of an existing ``.npz`` reference."""

    def parse(text: str) -> str:
        from ..references import VARIANTS

        names = (*extra, *VARIANTS)
        if text in names:
            return text
        if allow_npz and (text.endswith(".npz") or os.sep in text):
            if not Path(text).is_file():
                raise _type_error("an existing .npz reference file", text)
            return text
        npz = " or an existing .npz reference file" if allow_npz else ""
        raise _type_error(f"a reference variant: one of {', '.join(names)}{npz}", text)

    parse.__name__ = "variant"
    return parse


def env_id_arg(text: str) -> str:
    """A registered environment id, or ``all``."""
    from ..envs.registration import env_table

    if text == "all" or text in env_table():
        return text
    raise _type_error("a registered environment id (e.g. V2P/PlaceOrange-XHand-v0; "
                      "`v2p list` shows them) or 'all'", text)


def expand(values: Sequence[str] | str | None, every: Sequence[str]) -> list[str]:
    """Parsed names -> the list to run: ``all`` anywhere gives ``every``; order kept, no
    duplicates; None or empty gives ``[]``."""
    if values is None:
        return []
    values = [values] if isinstance(values, str) else list(values)
    if "all" in values:
        return list(every)
    return list(dict.fromkeys(values))


# --------------------------------------------------------------------------- output


def print_table(rows: list[dict[str, object]], title: str) -> None:
    """A rich table of ``rows`` (dicts with the same keys) on stdout."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    console.width = max(console.width, 120)  # pipes and CI default to 80 columns
    if not rows:
        console.print(f"{title}: nothing to show")
        return
    table = Table(title=title)
    for key in rows[0]:
        table.add_column(key, justify="right" if key != "model" else "left", no_wrap=True)
    for row in rows:
        table.add_row(*(str(v) for v in row.values()))
    console.print(table)


# --------------------------------------------------------------------------- error policy

_INPUT_ERRORS = (UserError, FileNotFoundError, PermissionError, NotADirectoryError,
                 IsADirectoryError, zipfile.BadZipFile, pickle.UnpicklingError)


def _raised_by_package(exc: BaseException) -> bool:
    """True when the innermost frame of ``exc``'s traceback is v2p_envs code (a deliberate
    validation ``raise``), not numpy/torch/... internals."""
    tb = exc.__traceback__
    if tb is None:
        return False
    last = traceback.extract_tb(tb)[-1]
    return Path(last.filename).resolve().is_relative_to(PACKAGE_DIR)


def is_user_error(exc: BaseException) -> bool:
    from ..demo import DemoValidationError

    if isinstance(exc, _INPUT_ERRORS + (DemoValidationError,)):
        return True
    return isinstance(exc, ValueError) and _raised_by_package(exc)


def describe(exc: BaseException) -> str:
    """The one-line text of a user error."""
    if isinstance(exc, OSError) and exc.filename and not isinstance(exc, UserError):
        reason = exc.strerror or type(exc).__name__
        return f"{exc.filename}: expected a readable file or folder, got {reason.lower()}"
    return one_line(str(exc)) or type(exc).__name__


def run(args: argparse.Namespace) -> int:
    """Run ``args.func(args)`` under the error policy; returns the exit code."""
    try:
        return int(args.func(args) or 0)
    except Exception as exc:
        if getattr(args, "debug", False) or not is_user_error(exc):
            raise
        print(f"v2p {args.cmd}: error: {describe(exc)}", file=sys.stderr)
        return 2

"""The run of a command: its context (streams, protected paths), its output, its parser.

A command checks its outputs (:meth:`Context.plan`), calls the library and returns
:meth:`Context.emit` of an :class:`Output`, the one place where files are written and the
result printed (stdout; messages to stderr).  Light: ``--help`` loads it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from camnoise._atomic import atomic_write_all, check_output_path
from camnoise.errors import CamnoiseError, InvalidInputError
from camnoise.nlf import jsonable

__all__: list[str] = []

PROG = "camnoise"
DEFAULT_OUT = "camnoise-out"

#: What an output file holds: bytes, text, a JSON document, or a function
#: ``write(path, protect) -> Path | list[Path]`` for files only a library can write.
Content = bytes | str | dict[str, Any] | Callable[[Path, tuple[Path, ...]], Any]

_SCALAR = r"(?:-?\d[\d.eE+-]*|true|false|null)"
_FLAT = re.compile(r"\[\s*(" + _SCALAR + r"(?:,\s*" + _SCALAR + r")*)\s*\]")


def _json_text(doc: dict[str, Any]) -> str:
    """Return indented JSON with each list of numbers on one line (a third smaller).

    Only lists the indentation broke are joined: a newline is never inside a JSON string.
    """
    text = json.dumps(jsonable(doc), indent=2, allow_nan=False)
    return _FLAT.sub(lambda m: "[" + re.sub(r",\s+", ", ", m.group(1)) + "]"
                     if "\n" in m.group(0) else m.group(0), text) + "\n"


@dataclass
class Output:
    """What a command produced: the ``--json`` document, else the text; the files, in order."""

    document: dict[str, Any]
    text: str
    files: dict[Path, Content] = field(default_factory=dict)
    status: int = 0
    error: str | None = None


class Context:
    """One run of a command: its arguments, streams and the paths outputs must not replace."""

    def __init__(self, args: argparse.Namespace, argv: list[str], stdout: TextIO,
                 stderr: TextIO) -> None:
        self.args = args
        self.argv = argv
        self.stdout = stdout
        self.stderr = stderr
        self.protect: list[Path] = []
        self.written: list[Path] = []
        self.notes: list[str] = []
        self.meta: dict[Path, dict[str, Any]] = {}  # each image read: its Frame.meta

    @property
    def no_write(self) -> bool:
        """``--no-write``: the command prints its result and writes no file."""
        return bool(getattr(self.args, "no_write", False))

    def out(self, text: str = "") -> None:
        self.stdout.write(text + "\n")

    def info(self, text: str) -> None:
        if not self.args.quiet:
            self.stderr.write(f"{PROG}: {text}\n")

    def error(self, text: str) -> None:
        self.stderr.write(f"{PROG}: error: {text}\n")

    def show_progress(self) -> bool:
        return not self.args.quiet and _isatty(self.stderr)

    def bar(self, iterable: Iterable[Any], *, total: int | None, desc: str) -> Iterator[Any]:
        """Iterate with a tqdm bar on stderr (only on a terminal and without --quiet)."""
        if not self.show_progress():
            yield from iterable
            return
        from tqdm.auto import tqdm

        with tqdm(iterable, total=total, desc=desc, file=self.stderr, leave=False) as bar:
            yield from bar

    @contextlib.contextmanager
    def steps(self, n: int, desc: str) -> Iterator[Callable[..., None]]:
        """Show a bar of ``n`` steps; the function yielded advances it (ignoring arguments)."""
        it = iter(self.bar(range(n), total=n, desc=desc))
        next(it, None)
        try:
            yield lambda *_: next(it, None)  # type: ignore[func-returns-value]
        finally:
            for _ in it:  # close the bar
                pass

    def out_dir(self) -> Path:
        """Return the ``--out`` directory (default ``./camnoise-out``), checked to be writable."""
        d = Path(self.args.out or DEFAULT_OUT)
        if self.no_write:
            return d
        if d.exists() and not d.is_dir():
            msg = f"--out {d} exists and is not a directory; give a directory"
            raise InvalidInputError(msg)
        _check_writable_dir(d, "--out")
        return d

    def plan(self, paths: Iterable[Path], *, flag: str = "--out") -> None:
        """Check every planned output before the work; an error names ``flag``.

        Not an input, not a directory, in a directory that can be created and written.
        """
        planned = [Path(p) for p in paths]
        if self.no_write:
            return
        for p in planned:
            check_output_path(p, self.protect)
        for parent in dict.fromkeys(p.parent for p in planned):
            _check_writable_dir(parent, flag)
        old = [p for p in planned if p.is_file()]
        if old:
            names = ", ".join(p.name for p in old[:4]) + (", ..." if len(old) > 4 else "")
            self.info(f"replacing {len(old)} file{'s' if len(old) > 1 else ''} of an earlier "
                      f"run in {old[0].parent}: {names}")

    def write(self, files: dict[Path, Content]) -> None:
        """Write files now, all or none, atomically (nothing with ``--no-write``).

        Never onto a protected path; :meth:`emit` lists them.
        """
        protect = tuple(self.protect)
        staged: dict[Path, bytes] = {}  # written together after the writers (all or none)
        for path, content in ({} if self.no_write else files).items():
            if callable(content):
                done = content(path, protect)
                self.written += done if isinstance(done, list) else [Path(done)]
                continue
            if isinstance(content, dict):
                content = _json_text(content)
            if isinstance(content, str):
                content = content.encode("utf-8")
            staged[Path(path)] = content
        self.written += atomic_write_all(staged, protect=protect)

    def emit(self, output: Output) -> int:
        """Write the output's files, print its result and list the files written; its status."""
        self.write(output.files)
        if self.args.json:
            self.out(json.dumps(jsonable(output.document), indent=2, allow_nan=False))
        else:
            self.out(output.text)
        for note in self.notes:
            self.info(f"note: {note}")
        for p in self.written:
            self.info(f"wrote {p}")
        if output.error:
            self.error(output.error)
        return output.status


def _check_writable_dir(d: Path, flag: str) -> None:
    """Raise unless files can be created in ``d`` (a probe in its nearest existing ancestor)."""
    probe_dir = d
    while not probe_dir.exists() and probe_dir.parent != probe_dir:
        probe_dir = probe_dir.parent
    if probe_dir.exists() and not probe_dir.is_dir():
        msg = (f"{flag}: cannot create {d}: {probe_dir} is a file, not a directory; "
               f"choose another {flag}")
        raise InvalidInputError(msg)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".camnoise-probe.", dir=probe_dir)
    except OSError as exc:
        msg = (f"{flag}: cannot write into {d} ({exc.strerror or exc} in {probe_dir}); "
               f"choose a writable {flag}")
        raise InvalidInputError(msg) from None
    os.close(fd)
    os.unlink(tmp)


def one_line(exc: BaseException) -> str:
    """Return an exception's message on one line (its type name when it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


@contextlib.contextmanager
def about(path: Any) -> Iterator[None]:
    """Name ``path`` in any camnoise error raised inside (unless its message names it)."""
    try:
        yield
    except CamnoiseError as exc:
        text, name = str(exc), str(path)
        if name in text or Path(name).name in text:
            raise
        named = type(exc).__new__(type(exc))
        named.args = (f"{name}: {text}",)
        named.__dict__.update(vars(exc))
        raise named from exc


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose messages go to the streams main() was given.

    Options are never abbreviated (``--out`` is not taken for ``--output``).
    """

    stdout: TextIO | None = None
    stderr: TextIO | None = None
    #: Sub-command name -> its parser (on the top-level parser).
    commands: dict[str, argparse.ArgumentParser] = {}  # noqa: RUF012

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def _print_message(self, message: str, file: Any = None) -> None:
        if not message:
            return
        if file is None or file is sys.stdout:
            file = Parser.stdout or sys.stdout
        elif file is sys.stderr:
            file = Parser.stderr or sys.stderr
        file.write(message)

"""What every ``python -m dhagrasp_warp.*`` command shares: the argument parser (help with shown
defaults, one-line errors), argument types for counts and sizes, input checks that run before
the work (device, output path), Warp's start-up messages off unless ``--verbose``, and one error
path: bad input ends as the line ``<prog>: error: <file>: <problem>`` and exit code 2.

Nothing here runs at import; the commands call it from their ``main``.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import zipfile
from pathlib import Path

EXIT_BAD_INPUT = 2
"""Exit code of every command for bad input (arguments, files, device), as argparse uses."""


class InputError(ValueError):
    """Bad input found by a command's checks; the message names the argument or file."""


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions as written; every option's help ends with its default (unless it has none)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "%(default)" in text or "default" in text.lower():
            return text
        if action.default is None or action.default is False or action.default == argparse.SUPPRESS \
                or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)"


class ArgumentParser(argparse.ArgumentParser):
    """argparse with shown defaults, a ``--verbose`` flag and a one-line error (exit code 2).

    Subcommand parsers made with ``add_subparsers().add_parser`` are of this class too."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        self.add_argument("--verbose", action="store_true", default=argparse.SUPPRESS,
                          help="show Warp's start-up and module-load messages")

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see --help)\n")


def _number(kind, minimum: float, inclusive: bool, what: str):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not (value >= minimum if inclusive else value > minimum) or value != value:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return value

    parse.__name__ = what  # argparse names the type in "invalid <type> value" messages
    return parse


positive_int = _number(int, 1, True, "a positive integer")
non_negative_int = _number(int, 0, True, "an integer >= 0")
positive_float = _number(float, 0.0, False, "a positive number")
non_negative_float = _number(float, 0.0, True, "a number >= 0")


def fraction(text: str) -> float:
    """A number in [0, 1] (argparse type)."""
    value = non_negative_float(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1], got {text}")
    return value


def check_device(device: str | None, backend: str = "torch") -> None:
    """Refuse ``device`` (``cpu``, ``cuda``, ``cuda:N``; None = the library's default) unless this
    machine has it. ``backend`` is ``torch`` or ``warp``: whose CUDA support is asked."""
    if device is None or device == "cpu":
        return
    name, _, index = device.partition(":")
    if name != "cuda" or (index and not index.isdigit()):
        raise InputError(f"--device {device}: expected cpu, cuda or cuda:N")
    if backend == "warp":
        import warp as wp

        count = wp.get_cuda_device_count()
    else:
        import torch

        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if count == 0:
        raise InputError(f"--device {device}: CUDA is not available on this machine ({backend} sees no GPU)")
    if index and int(index) >= count:
        raise InputError(f"--device {device}: this machine has {count} CUDA device(s)")


def check_out_dir(path, option: str = "--out") -> None:
    """An output folder: refuse a path that names an existing file (or lies under one)."""
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise InputError(f"{option} {path}: {q} is a file, a folder is expected")
            return


def check_out_file(path, option: str = "--out") -> None:
    """An output file: refuse a path that names an existing folder, or whose folder is a file."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{option} {path}: is a folder, a file is expected")
    check_out_dir(p.parent, option)


def check_in_path(path, option: str, kind: str = "any") -> None:
    """An input path that must exist (``kind``: any, file or dir)."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{path}: no such file or folder ({option})")
    if kind == "file" and not p.is_file():
        raise InputError(f"{path}: is a folder, a file is expected ({option})")
    if kind == "dir" and not p.is_dir():
        raise InputError(f"{path}: is a file, a folder is expected ({option})")


def check_dataset(folder, codes=None, option: str = "DATASET") -> None:
    """An input dataset folder: its manifest, and the grasp file of every object (or of ``codes``)
    readable, before any model or kernel is built. Raises DatasetError naming the file."""
    check_in_path(folder, option, "dir")
    from .store.reader import Dataset  # numpy and the reader load only where a command checks a dataset

    ds = Dataset(folder)
    for code in codes or ds.codes:
        ds.grasps(code)


def quiet_warp(verbose: bool = False) -> None:
    """Unless ``verbose``: Warp logs warnings only (no module-load lines), and its start-up (whose
    native code prints a CUDA-driver warning on a machine without a GPU) runs with stderr muted.
    Called at the start of a command, never at import."""
    if verbose:
        return
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            wp.init()  # a no-op once Warp has started
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _file_of(exc: BaseException) -> str | None:
    """The file a reader was reading when ``exc`` was raised (numpy's load, zipfile, open)."""
    tb, found = exc.__traceback__, None
    while tb is not None:
        f = tb.tb_frame
        for key in ("file", "filename", "fname", "path", "file_obj"):
            v = f.f_locals.get(key)
            if isinstance(v, (str, os.PathLike)):
                found = os.fspath(v)
                break
            name = getattr(v, "name", None)
            if isinstance(name, str):
                found = name
                break
        self = f.f_locals.get("self")
        if isinstance(self, zipfile.ZipFile) and isinstance(self.filename, str):
            found = self.filename
        tb = tb.tb_next
    return found


def describe(exc: BaseException) -> str:
    """One line for a bad-input exception: ``<file>: <problem>`` where the file is known."""
    if isinstance(exc, zipfile.BadZipFile):
        where = _file_of(exc)
        return f"{where or 'an .npz file'}: not a readable .npz archive, truncated or corrupt ({exc})"
    if isinstance(exc, EOFError):
        where = _file_of(exc)
        return f"{where or 'a file'}: ends too early, truncated ({exc or 'EOF'})"
    if isinstance(exc, OSError) and exc.filename is not None:
        return f"{exc.filename}: {exc.strerror or exc}"
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, ValueError) and "allow_pickle" in text:
        where = _file_of(exc)
        return f"{where or 'a file'}: not a numpy file of this project (random bytes, or pickled data: {text})"
    return text


INPUT_ERRORS = (ValueError, OSError, zipfile.BadZipFile, EOFError)
"""What a command turns into one line and exit code 2: DatasetError, MeshError, ParseError and
the input checks are ValueErrors; missing or unreadable files are OSErrors; a truncated .npz is a
BadZipFile or EOFError."""


def command(prog: str):
    """Decorator of a command's ``main(argv) -> int``: bad input (INPUT_ERRORS) becomes the line
    ``<prog>: error: <problem>`` on stderr and exit code 2; argparse's exits (--help, bad arguments)
    become return values too, so that ``main(argv)`` called in process returns its exit code."""

    def wrap(main):
        @functools.wraps(main)
        def run(argv=None) -> int:
            try:
                return main(argv) or 0
            except SystemExit as e:
                if e.code is None or isinstance(e.code, int):
                    return e.code or 0
                print(e.code, file=sys.stderr)
                return 1
            except INPUT_ERRORS as e:
                print(f"{prog}: error: {describe(e)}", file=sys.stderr)
                return EXIT_BAD_INPUT

        return run

    return wrap


def start(args: argparse.Namespace, device: str | None = None, backend: str = "torch") -> None:
    """What a command does after parsing, before work: Warp quiet unless --verbose, then the
    device check."""
    quiet_warp(getattr(args, "verbose", False))
    check_device(device, backend)


def add_objects(p: argparse.ArgumentParser, help: str = "only these object codes (default: all)", **kw) -> None:
    """``--objects CODE ...`` (dest ``objects``), with ``--codes`` kept as a hidden alias."""
    nargs = kw.pop("nargs", "+")
    p.add_argument("--objects", nargs=nargs, metavar="CODE", help=help, **kw)
    p.add_argument("--codes", nargs=nargs, dest="objects", help=argparse.SUPPRESS)


def add_max_grasps(p: argparse.ArgumentParser, help: str, **kw) -> None:
    """``--max-grasps N`` (dest ``max_grasps``, a positive int), with ``--limit`` as a hidden alias."""
    p.add_argument("--max-grasps", type=positive_int, metavar="N", help=help, **kw)
    p.add_argument("--limit", type=positive_int, dest="max_grasps", help=argparse.SUPPRESS)


def add_candidates(p: argparse.ArgumentParser) -> None:
    """``--candidates K`` (Text2Dir sampling): draw K times as many direction samples, keep the most central."""
    p.add_argument("--candidates", type=positive_int, default=1, metavar="K",
                   help="Text2Dir draws K times as many direction samples and keeps the most central "
                        "(text2dir.model.consensus; default: %(default)s, plain draws)")


def add_device(p: argparse.ArgumentParser, default: str | None = "cpu", help: str | None = None) -> None:
    p.add_argument("--device", default=default, help=help or "cpu, cuda or cuda:N")


def add_any_size(p: argparse.ArgumentParser) -> None:
    from .objects import SIZE_RANGE

    p.add_argument("--any-size", action="store_true",
                   help=f"accept objects whose bounding-box diagonal after scaling lies outside "
                        f"{SIZE_RANGE[0]:g}..{SIZE_RANGE[1]:g} m (the hands' size range)")

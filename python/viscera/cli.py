# SPDX-License-Identifier: GPL-3.0-or-later
"""The ``viscera`` command: one command, with verbs.

Each verb lives in its own module, which provides ``add_arguments(parser)`` and ``run(args) -> int``.
A user's mistake (bad option, bad file, absurd parameter) ends with one line on stderr and exit
code 2; nothing else is printed for it.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import warnings
from pathlib import Path

from viscera.io import _shown as shown  # a path as a message shows it (a newline in it escaped: one line)

# verb -> (module, help); a verb with sub-verbs names a module per sub-verb
VERBS = {
    "study": {
        "consistency": ("viscera.study.consistency", "the block consistency study (paper Figs. 1-3)"),
    },
    "bench": {
        "step": ("viscera.bench", "springs per second of one explicit step (--integrators: integrator comparison)"),
        "refine": ("viscera.bench_refine", "latency of one online insertion and removal, beside bare CGAL"),
    },
    "mesh": ("viscera.mesh_cli", "make, convert and inspect tetrahedral meshes"),
    "scenario": {
        "organ": ("viscera.scenario.organ_cli", "a probe indents an organ: low, high and multires models (Fig. 4)"),
    },
    "view": ("viscera.view", "a picture of a tet mesh or a time series (.pvd): a window, or --out FILE.png"),
}


class UserError(Exception):
    """A mistake of the user's: reported as one line on stderr with exit code 2."""


# --- argument types: every mistake is caught while parsing, before any work starts -----------------

def integer(low: int, high: int):
    """An argparse type: an integer in [low, high]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be between {low} and {high}, got {value}")
        return value
    parse.__name__ = "integer"
    return parse


def number(low: float, high: float, unit: str = "", *, low_included: bool = False):
    """An argparse type: a finite number in (low, high] (low exclusive), or [low, high] when
    ``low_included``."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        above = value >= low if low_included else value > low
        if not (math.isfinite(value) and above and value <= high):
            bound = f"at least {low:g}" if low_included else f"above {low:g}"
            raise argparse.ArgumentTypeError(f"must be a finite number {bound} and at most {high:g}{unit}, got {text}")
        return value
    parse.__name__ = "number"
    return parse


def output_file(text: str) -> Path:
    """An argparse type: a file to write, not a folder itself; its folder may be missing where the
    nearest folder that exists above it is writable (main makes it once every argument is good, as an
    output_folder's run makes its folder)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{shown(text)} is a folder, expected a file name")
    folder = path.parent
    existing = next((p for p in (folder, *folder.parents) if p.exists()), Path("."))
    if not existing.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write {shown(text)}: {shown(existing)} is a file, not a folder")
    if not os.access(existing, os.W_OK) or not _can_create_in(existing):
        raise argparse.ArgumentTypeError(f"cannot write {shown(text)}: the folder {shown(existing)} is not writable")
    return path


def _can_create_in(folder: Path) -> bool:
    """Whether a file can be made in the folder: os.access says yes to root on a read-only file system
    (/sys), where the write then failed after the work; a temporary file is made and removed."""
    import tempfile

    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def _make_output_folders(args: argparse.Namespace) -> None:
    """Makes the missing folders of the outputs (the Paths of output_file and output_folder: the inputs
    that are Paths exist), after every argument was checked, so that a refused command leaves none."""
    for name, value in vars(args).items():
        for item in value if isinstance(value, (list, tuple)) else (value,):
            if isinstance(item, Path) and not name.startswith("_") and not item.exists():
                item.parent.mkdir(parents=True, exist_ok=True)  # (OSError: one line, exit 2)


def output_folder(text: str) -> Path:
    """An argparse type: a folder to write into (made if missing), not a file."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{shown(text)} is a file, expected a folder")
    existing = next((p for p in (path, *path.parents) if p.exists()), Path("."))
    if not os.access(existing, os.W_OK) or not _can_create_in(existing):
        raise argparse.ArgumentTypeError(f"cannot write into {shown(text)}: {shown(existing)} is not writable")
    return path


def _check_json_target(args: argparse.Namespace) -> None:
    """--json names neither a file the command reads nor one it writes (nor its --out folder, nor a
    file in it that the command's module lists in its ``outputs(args)``), by path or as the same file
    (a hard link): the JSON would overwrite it, or be lost after the run. Raises UserError."""
    target = getattr(args, "json", None)
    if target is None:
        return
    resolved = Path(target).resolve()
    for name, value in vars(args).items():
        if name == "json" or name.startswith("_"):
            continue
        for item in value if isinstance(value, (list, tuple)) else (value,):
            # outputs are Paths (output_file, output_folder); inputs may be plain strings: those that
            # name an existing file or folder count
            if isinstance(item, Path) or (isinstance(item, str) and item and os.path.exists(item)):
                if Path(item).resolve() == resolved or (resolved.exists() and os.path.exists(item)
                                                        and os.path.samefile(item, resolved)):
                    raise UserError(f"--json {shown(args.json)} is also the path given as {name}: "
                                    f"give the JSON a file of its own")
    outputs = getattr(importlib.import_module(args._module), "outputs", None)
    for path in outputs(args) if outputs else ():
        written = Path(path).resolve()
        if written == resolved or written in resolved.parents:
            raise UserError(f"--json {shown(args.json)} is {'in ' if written != resolved else ''}{shown(path)}, which "
                            f"the command writes itself: give the JSON a file of its own")


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (exit code 2)."""

    def error(self, message: str):
        command = self.prog.removeprefix("viscera").strip()
        message = " ".join(message.splitlines())  # (argparse quotes a bad value; a newline in it stays on the line)
        self.exit(2, f"viscera: error: {message} (see viscera {command + ' ' if command else ''}--help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="viscera", description="Real-time soft-tissue deformation engine.")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb, spec in VERBS.items():
        if isinstance(spec, tuple):
            module, help_ = spec
            sub = verbs.add_parser(verb, help=help_)
            importlib.import_module(module).add_arguments(sub)
            sub.set_defaults(_module=module)
        else:
            group = verbs.add_parser(verb, help=f"{verb} commands")
            subverbs = group.add_subparsers(dest="subverb", required=True, metavar="WHAT")
            for subverb, (module, help_) in spec.items():
                sub = subverbs.add_parser(subverb, help=help_)
                importlib.import_module(module).add_arguments(sub)
                sub.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
    except SystemExit as end:  # a usage error (2, its line printed) or --help (0)
        return int(end.code or 0)
    try:
        _check_json_target(args)
        _make_output_folders(args)
        with warnings.catch_warnings():
            shown_before: set[str] = set()
            warnings.showwarning = lambda message, category, *rest: _show_warning(message, category, shown_before)
            return int(importlib.import_module(args._module).run(args) or 0)
    except (UserError, ValueError, OSError) as error:  # OSError: a file not found, not writable, a full disk...
        print(f"viscera: error: {_first_line(error)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("viscera: interrupted", file=sys.stderr)
        return 130
    except RuntimeError as error:  # the engine's numerical faults (DivergenceError): not the user's mistake
        import viscera
        from viscera.study.consistency import StudyError

        if isinstance(error, StudyError):  # a study's run that gave no result
            print(f"viscera: study failed: {_first_line(error)}", file=sys.stderr)
            return 1
        if not isinstance(error, viscera.DivergenceError):
            raise
        print(f"viscera: diverged: {_first_line(error)}", file=sys.stderr)
        return 1


def _show_warning(message, category, shown_before: set[str]) -> None:
    """A warning (MeshWarning: a suspicious mesh) as the command's other warnings: one line on stderr,
    once a run (the organ's models each warn of the same mesh)."""
    text = " ".join(str(message).split()) or category.__name__
    if text not in shown_before:
        shown_before.add(text)
        print(f"viscera: warning: {text}", file=sys.stderr)


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    if isinstance(error, OSError) and error.filename is not None:  # (its text quotes the name, newlines and all)
        text = f"{error.strerror or type(error).__name__}: {shown(error.filename)}"
    return text.splitlines()[0] if text else type(error).__name__


if __name__ == "__main__":
    sys.exit(main())

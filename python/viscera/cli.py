# SPDX-License-Identifier: GPL-3.0-or-later
"""The ``viscera`` command: one command, with verbs.

Each verb lives in its own module, which provides ``add_arguments(parser)`` and ``run(args) -> int``.
A user's mistake (bad option, bad file, absurd parameter) ends with one line on stderr and exit
code 2; nothing else is printed for it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# verb -> (module, help); a verb with sub-verbs names a module per sub-verb
VERBS = {
    "study": {
        "consistency": ("viscera.study.consistency", "the block consistency study (paper Figs. 1-3)"),
    },
    "bench": {
        "step": ("viscera.bench", "springs per second of one explicit step (--integrators: integrator comparison)"),
    },
    "mesh": ("viscera.mesh_cli", "make, convert and inspect tetrahedral meshes"),
}


class UserError(Exception):
    """A mistake of the user's: reported as one line on stderr with exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (exit code 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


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
    args = _parser().parse_args(argv)
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except (UserError, ValueError, FileNotFoundError, FileExistsError, IsADirectoryError, NotADirectoryError,
            PermissionError) as error:
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        print(f"viscera: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""The ``tacdex`` command line: one subcommand per job.

Each subsystem registers its own subcommands from a small ``cli`` module of its own (listed
in :data:`COMMAND_MODULES`), so this file stays a dispatcher. Heavy imports happen inside
the command functions, so ``tacdex --help`` is fast.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib
import os
import sys
from collections.abc import Callable

from tacdex.errors import TacdexError

#: Modules that expose ``register(subparsers)``; each adds its subcommands and sets
#: ``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code).
COMMAND_MODULES: tuple[str, ...] = (
    "tacdex.demo",
    "tacdex.sim.cli",
    "tacdex.bench",
    "tacdex.perception.cli",
    "tacdex.datasets.cli",
    "tacdex.control.cli",
    "tacdex.control.run_cli",
    "tacdex.control.pusher_slider.cli",
    "tacdex.perception.cnn.cli",
)


def build_parser() -> argparse.ArgumentParser:
    """Build the full ``tacdex`` argument parser from every registered module."""
    parser = argparse.ArgumentParser(
        prog="tacdex",
        description="Tactile perception and control with simulated GelSlim sensors.",
    )
    from tacdex import __version__

    parser.add_argument(
        "--version", action="version", version=f"tacdex {__version__}", help="print the version"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def quiet_import_pybullet() -> None:
    """Import pybullet without its C-level banner.

    pybullet prints its build time at import (on stderr in today's wheels, on stdout in
    some builds, where it would corrupt the JSON that commands print there); importing it
    once here, with both descriptors pointed at the null device, keeps every command's
    output and error messages clean for every later import. An import error still raises.
    """
    if "pybullet" in sys.modules:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        import pybullet  # noqa: F401

        libc = ctypes.CDLL(None)
        libc.fflush(None)
    except OSError:  # pragma: no cover - no libc to flush (non-POSIX)
        pass
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


def dispatch(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    """Parse ``argv``, run the chosen command; tacdex errors print and give exit code 2."""
    args = parser.parse_args(argv)
    quiet_import_pybullet()
    try:
        return int(args.func(args) or 0)
    except TacdexError as exc:
        print(f"tacdex {args.command}: error: {exc}", file=sys.stderr)
        return 2


def one_blas_thread() -> None:
    """Hold numpy's BLAS (OpenBLAS) to one thread in this process and its workers unless
    ``OPENBLAS_NUM_THREADS`` is set: every command runs single-threaded per frame (dataset
    commands scale out over processes), and BLAS threads only wait on each other and on
    other processes there. Takes effect only before numpy is first imported."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``tacdex`` console script; returns the process exit code."""
    one_blas_thread()
    return dispatch(build_parser(), argv)


def standalone_main(
    register: Callable[[argparse._SubParsersAction], None], argv: list[str] | None = None
) -> int:
    """Entry of one command module run on its own (``python -m ...``, ``torchrun -m ...``)."""
    parser = argparse.ArgumentParser(prog="tacdex")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    register(sub)
    return dispatch(parser, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

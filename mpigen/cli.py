"""The `mpigen` command line: a thin shell that dispatches to each stage's command module.

Each command lives in the package that owns it and exposes two functions:

    add_arguments(parser: argparse.ArgumentParser) -> None
    run(args: argparse.Namespace) -> int

A command is listed only when its module exists, so `mpigen --help` never shows a command that is
not built yet. A command line that names a command imports that command's module only (`mpigen
generate` never imports torch through `training`, ≈ 3 CPU-s a job; `mpigen --help` imports all).
Bad input (a `UsageError` or `ValueError` raised while parsing or validating) prints one line on
stderr and exits with code 2; any other `MpigenError` (a job that failed for a reason
other than its input, e.g. a task beyond its retries) prints one line and exits with code 1.

OMPL 1.7.0 crashes in interpreter teardown after planning correctly; a process that imported
`ompl` therefore leaves through `os._exit` after flushing, so the exit code survives. A command
module may also set `EXIT_WITHOUT_TEARDOWN = True` when its `run` leaves nothing for the teardown
to finish (`generate`: every shard is committed or removed, the index written and the lease
released before it returns); it then leaves the same way, without unloading Ray, pyarrow and zarr
(≈ 0.15 s of a 2-core job's wall, with every core idle).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys
from collections.abc import Sequence

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "generate": ("datagen.commands.generate", "generate a dataset on Ray (no arguments: the demo job)"),
    "stats": ("datagen.commands.stats", "statistics of a dataset's committed shards"),
    "validate": ("datagen.commands.validate", "check a dataset: schema, checksums, re-verification"),
    "warmup": ("datagen.commands.warmup", "compile the solver's numba kernels ahead of the first job"),
    "render": ("mpigen.render", "render a PNG of the robot, a scene or a trajectory"),
    "plan": ("experts.commands.plan", "run an expert on problems from a JSON file"),
    "train": ("training.commands.train", "train the MπNets policy from a dataset"),
}


def _named_command(argv: Sequence[str] | None) -> str | None:
    """The command `argv` names (its first argument not starting with '-'), if it is one of COMMANDS."""
    args = sys.argv[1:] if argv is None else argv
    first = next((a for a in args if not a.startswith("-")), None)
    return first if first in COMMANDS else None


def _available(only: str | None = None) -> dict[str, tuple[str, str]]:
    """The commands whose module exists (`only`: that command alone, when it names one)."""
    out = {}
    for name, (module, help_) in COMMANDS.items():
        if only is not None and name != only:
            continue
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            found = False
        if found:
            out[name] = (module, help_)
    return out


def build_parser(only: str | None = None) -> tuple[argparse.ArgumentParser, dict[str, object]]:
    """The parser and command modules: every available command's, or only the `only` command's."""
    from mpigen import __version__

    parser = argparse.ArgumentParser(prog="mpigen", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"mpigen {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules: dict[str, object] = {}
    for name, (module_name, help_) in _available(only).items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_, description=help_)
        module.add_arguments(p)
        modules[name] = module
    return parser, modules




def _run(argv: Sequence[str] | None) -> int:
    from mpigen.errors import MpigenError, UsageError

    parser, modules = build_parser(_named_command(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad flags, 0 on --help
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return int(modules[args.command].run(args) or 0)
    except (UsageError, ValueError, FileNotFoundError) as exc:
        print(f"mpigen {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except MpigenError as exc:
        print(f"mpigen {args.command}: failed: {_one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"mpigen {args.command}: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command and return its exit code (in-process callers and tests use this)."""
    return _run(argv)


def _skips_teardown(argv: Sequence[str] | None) -> bool:
    """Whether the process leaves through os._exit: it imported ompl, or the command it ran
    declares EXIT_WITHOUT_TEARDOWN (see the module docstring)."""
    if any(name == "ompl" or name.startswith("ompl.") for name in sys.modules):
        return True
    name = _named_command(argv)
    module = sys.modules.get(COMMANDS[name][0]) if name is not None else None
    return bool(getattr(module, "EXIT_WITHOUT_TEARDOWN", False))


def entry(argv: Sequence[str] | None = None) -> None:
    """Console-script entry point: run, flush, and leave with the exit code.

    Leaves through os._exit (after flushing the streams and logging's handlers) when ompl was
    imported or the command declares EXIT_WITHOUT_TEARDOWN (see the module docstring), so the code
    survives and no teardown is paid for.
    """
    code = main(argv)
    if _skips_teardown(argv):
        import logging

        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.stdout.flush()
    sys.stderr.flush()
    raise SystemExit(code)


if __name__ == "__main__":
    entry()

"""The `gfexp` command line: `gfexp run|table|compare|report|train|eval|viz|plugins|data|bench ...`.

Each command lives in its own module, imported only when that command runs, exposing
`add_arguments(parser)` and `main(args) -> int`. A command module imports nothing heavy (torch) at
module level, so `gfexp COMMAND --help` answers at once; `main` imports what it needs. Exit status:
0 success, 2 bad input (one line naming file, key and allowed values, then details), 1 failure
inside a run.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import sys

import gfexp
from gfexp.allocator import keep_freed_memory
from gfexp.errors import RunFailure, UserError

# Writes that fail for want of room: a clear line and exit 1 (every file is written atomically, so
# nothing half-written is left), not a traceback.
DISK_FULL = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)

COMMANDS = {
    "data": ("gfexp.data.commands", "generate datasets, show samples, compute anchors"),
    "navsim": ("gfexp.integrations.navsim_commands", "NAVSIM predictions and submission pickles"),
    "train": ("gfexp.train_command", "train one config"),
    "eval": ("gfexp.eval.commands", "evaluate a run or checkpoint"),
    "diagnose": ("gfexp.eval.diagnose_command", "why a run scores what it does: anchor choice, map vs prior, baselines"),
    "run": ("gfexp.commands", "run a sweep"),
    "table": ("gfexp.report.commands", "render a sweep's table from the store"),
    "compare": ("gfexp.report.compare", "row A minus row B of a sweep: paired bootstrap over scenes and seeds"),
    "report": ("gfexp.report.report_command", "one Markdown + HTML page of a sweep: tables, curves, Pareto, failures, Gaussians"),
    "store": ("gfexp.store_check", "check a run store for damage (store check [--repair])"),
    "plugins": ("gfexp.plugins", "list registered components and where they came from"),
    "viz": ("gfexp.viz.commands", "write a rerun recording of a sample"),
    "bench": ("gfexp.bench", "measure one thing; --json for the bench convention"),
}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items())
    return (f"usage: gfexp COMMAND [ARGS]    (gfexp COMMAND --help; gfexp --version)\n\n"
            f"commands:\n{rows}\n")


def parse(parser: argparse.ArgumentParser, rest: list[str]) -> argparse.Namespace:
    """Options may come after `key=value` overrides (`gfexp run S.yaml train.epochs=2 --dry-run`),
    which plain `parse_args` refuses; argparse cannot intermix a command with sub-commands (`data`)
    or a REMAINDER (`bench`), and says so with a TypeError before it parses anything."""
    try:
        return parser.parse_intermixed_args(rest)
    except TypeError:
        return parser.parse_args(rest)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage(), end="")
        return 0
    if argv[0] in ("-V", "--version"):
        print(f"gfexp {gfexp.__version__}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"gfexp: error: unknown command {name!r}; allowed: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    keep_freed_memory()  # before torch allocates anything (gfexp/allocator.py)
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"gfexp {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    args = parse(parser, rest)
    try:
        return int(module.main(args) or 0)
    except UserError as exc:
        print(f"gfexp {name}: error: {exc}", file=sys.stderr)
        if exc.details:
            print(exc.details, file=sys.stderr)
        return exc.exit_code
    except RunFailure as exc:
        print(f"gfexp {name}: run failed: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"gfexp {name}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        if exc.errno not in DISK_FULL:
            raise
        print(f"gfexp {name}: error: cannot write {exc.filename or 'a file'}: {exc.strerror} (the disk is "
              "full, or a file size limit is set); no half-written file was left", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

"""The command line itself: `--version`, and `--help` of every command answering without torch
(importing it takes about 2 s; a command imports it in `main`, once it has work to do)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gfexp
from gfexp.cli import COMMANDS, main as cli

ROOT = Path(__file__).resolve().parent.parent

# In a fresh interpreter: each command's --help, in turn, then which ones had torch loaded after them.
PROBE = """
import contextlib, io, json, sys
from gfexp.cli import COMMANDS, main
helps = [[name] for name in COMMANDS] + [["data", sub] for sub in ("generate", "show", "anchors", "demo")]
helps += [["store", "check"], ["data", "navsim"], ["data", "navsim", "convert"], ["navsim", "predict"], ["navsim", "export"]]
seen = {}
for argv in helps:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            main([*argv, "--help"])
        except SystemExit as exc:
            assert exc.code == 0, (argv, exc.code)
    seen[" ".join(argv)] = {"torch": "torch" in sys.modules, "usage": out.getvalue().startswith("usage: gfexp")}
print(json.dumps(seen))
"""


def test_help_of_every_command_does_not_import_torch():
    done = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert set(COMMANDS) <= set(seen)
    assert all(v["usage"] for v in seen.values()), seen
    assert [argv for argv, v in seen.items() if v["torch"]] == []


def test_version(capsys):
    assert cli(["--version"]) == 0
    assert capsys.readouterr().out == f"gfexp {gfexp.__version__}\n"
    assert cli(["-V"]) == 0 and capsys.readouterr().out.startswith("gfexp 0.")

"""A corpus of malformed sweeps (malformed/*.yaml): each is rejected before anything launches, with
exit status 2 and a message naming the file and the dotted key (`# expect:` lines in each file)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from gfexp.cli import main as cli

CORPUS = sorted((Path(__file__).parent / "malformed").glob("*.yaml"))


def test_the_corpus_is_large_enough():
    assert len(CORPUS) >= 20


@pytest.mark.parametrize("source", CORPUS, ids=[p.stem for p in CORPUS])
def test_malformed_sweep_is_rejected_naming_the_key(source, tmp_path, capsys):
    expects = [line.split("# expect:", 1)[1].strip() for line in source.read_text().splitlines()
               if line.startswith("# expect:")]
    assert expects, f"{source.name} states no expectation"
    path = tmp_path / source.name
    shutil.copy(source, path)
    shutil.copytree(source.parent / "bases", tmp_path / "bases")  # base configs some files name
    store = tmp_path / "store"
    assert cli(["run", str(path), "--store", str(store)]) == 2
    err = capsys.readouterr().err
    first = err.splitlines()[0]
    assert first.startswith(f"gfexp run: error: {tmp_path}/")  # the sweep, or the base it names
    for expect in expects:
        assert expect in err, f"{source.name}: {expect!r} not in:\n{err}"
    assert not store.exists()  # nothing launched, nothing written

"""Registries: entry-point plugins (lazy, broken ones reported), `gfexp plugins` listing."""

from __future__ import annotations

import sys

import pytest

from gfexp.cli import main as cli
from gfexp.errors import UserError
from gfexp.registry import Registry


def _dist(site, name: str, entry_points: str) -> None:
    info = site / f"{name}-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(entry_points)


def test_entry_points_load_lazily_and_broken_plugins_are_listed(tmp_path, monkeypatch):
    site = tmp_path / "site"
    _dist(site, "demo-plugins", "[gfexp.demo_kind]\ngood = json:dumps\n"
                                "broken = no_such_module_for_gfexp_test:Thing\n")
    (site / "late_plugin_mod.py").write_text("LOADED = True\n")
    _dist(site, "late-plugin", "[gfexp.demo_kind]\nlate = late_plugin_mod:LOADED\n")
    monkeypatch.syspath_prepend(str(site))
    registry = Registry("demo_kind")
    assert "late_plugin_mod" not in sys.modules  # nothing imported before the first lookup
    assert registry.names() == ["good", "late"]
    assert registry.origins()["good"] == "entry point json:dumps (demo-plugins)"
    assert "ModuleNotFoundError" in registry.failed()["broken"]
    with pytest.raises(UserError) as err:
        registry.get("goood", key="model.demo.name", file="s.yaml")
    text = str(err.value)
    assert text.startswith("s.yaml: key 'model.demo.name': unknown demo_kind (got 'goood')")
    assert "allowed: good, late" in text and "did you mean 'good'?" in text
    assert "plugin 'broken' failed to import: no_such_module_for_gfexp_test:Thing" in err.value.details


def test_plugins_command_lists_where_entries_came_from(capsys):
    assert cli(["plugins", "--imports", "orch_jobs", "--kind", "job"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("job (")
    assert any(line.split() == ["echo", "imported", "module", "orch_jobs"] for line in out)
    assert any(line.split() == ["train_eval", "built-in", "(gfexp.runner)"] for line in out)
    assert cli(["plugins", "--kind", "engine"]) == 0
    engines = capsys.readouterr().out
    assert "local  built-in (gfexp.engine.local)" in engines and "ray    built-in (gfexp.engine.ray)" in engines

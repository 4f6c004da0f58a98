"""Who may import the synthetic world (`gfexp.world`), read from the code's import statements.

The world is one data source among others: models, the data layer and everything downstream see
data only through the contract (Features, Targets, SceneRecord) and `gfexp.data.open_split`, so a
run on NAVSIM or a plugin's data never loads the world. Imports inside functions count too.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "gfexp"
WORLD = "gfexp.world"

# file or folder (relative to gfexp/) -> (the world modules it may import, None = any; why)
ALLOWED = {
    "world/": (None, "the world itself"),
    "data/sources/synthetic.py": (None, "the synthetic source generates its datasets with the world"),
    "eval/closed_loop.py": (None, "closed-loop evaluation drives the world's simulator, by design"),
    "eval/pdm.py": ({"gfexp.world.control"}, "the scorer simulates plans with NAVSIM's LQR tracker, "
                    "the vehicle model the world's closed loop shares"),
    "data/sources/navsim/fixtures.py": (None, "the fixture writer renders the world's own scenes into "
                                        "NAVSIM's on-disk formats: there is no NAVSIM data here to test with"),
    "bench/score.py": ({"gfexp.world.scenarios"}, "the scorer's benchmark scores fresh world episodes "
                       "without rendering sensors, to time the scorer alone"),
}


def is_module(name: str, root: Path) -> bool:
    """Whether `name` (gfexp.x.y) is a module or package under `root` (the folder holding gfexp/)."""
    path = root.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imported_modules(path: Path, root: Path = PACKAGE.parent) -> set[str]:
    """Every module an `import` or `from ... import` in `path` loads, at any depth (functions too):
    `from gfexp.world import control` is gfexp.world.control, `from gfexp.world.sample import f`
    gfexp.world.sample; relative imports are resolved against the file's package."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = path.relative_to(root).with_suffix("").parts[:-1]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            parts = list(package[: len(package) - node.level + 1]) if node.level else []
            base = ".".join(parts + ([node.module] if node.module else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                out.add(sub if is_module(sub, root) else base)
    return out


def world_imports(path: Path, root: Path = PACKAGE.parent) -> set[str]:
    return {m for m in imported_modules(path, root) if m == WORLD or m.startswith(WORLD + ".")}


def allowance(rel: str):
    for where, rule in ALLOWED.items():
        if rel == where or (where.endswith("/") and rel.startswith(where)):
            return rule
    return ((), "")


def test_the_import_reader_sees_every_form_of_import(tmp_path):
    (tmp_path / "gfexp" / "viz").mkdir(parents=True)
    (tmp_path / "gfexp" / "world").mkdir()
    for name in ("gfexp/__init__.py", "gfexp/viz/__init__.py", "gfexp/world/__init__.py", "gfexp/world/sim.py",
                 "gfexp/world/sample.py", "gfexp/world/map.py", "gfexp/world/control.py"):
        (tmp_path / name).write_text("")
    file = tmp_path / "gfexp" / "viz" / "x.py"
    file.write_text("import numpy\nfrom gfexp.world import control\n"
                    "def f():\n    from gfexp.world.sample import lidar_points\n    from gfexp import world\n"
                    "    from ..world import sim\n    import gfexp.world.map as m\n    from . import y\n")
    assert world_imports(file, tmp_path) == {"gfexp.world.control", "gfexp.world.sample", "gfexp.world",
                                             "gfexp.world.sim", "gfexp.world.map"}
    assert "numpy" in imported_modules(file, tmp_path) and "gfexp.viz" in imported_modules(file, tmp_path)


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_only_allowed_modules_import_the_world(path):
    rel = path.relative_to(PACKAGE).as_posix()
    modules, why = allowance(rel)
    found = world_imports(path)
    if modules is None:
        return
    bad = found - set(modules)
    assert not bad, f"gfexp/{rel} imports {sorted(bad)}; allowed: {sorted(modules) or 'none'} ({why or 'no allowance'})"


def test_data_models_and_the_dataset_layer_import_no_world_module():
    """Stated on its own: the layers a new data source relies on never load the world (the world's
    own source and the NAVSIM fixture writer, which writes world scenes as NAVSIM files, excepted)."""
    writers = {PACKAGE / "data/sources/synthetic.py", PACKAGE / "data/sources/navsim/fixtures.py"}
    files = [p for p in (PACKAGE / "data").rglob("*.py") if p not in writers]
    files += list((PACKAGE / "models").rglob("*.py"))
    assert PACKAGE / "data/dataset.py" in files and len(files) > 20
    offenders = {p.relative_to(PACKAGE).as_posix(): sorted(world_imports(p)) for p in files if world_imports(p)}
    assert offenders == {}


def test_the_synthetic_source_does_import_the_world():
    """The allowance is used: were it not, the test above could not tell a move from a loss."""
    assert world_imports(PACKAGE / "data/sources/synthetic.py") >= {"gfexp.world.scenarios", "gfexp.world.sample"}
    assert world_imports(PACKAGE / "eval/pdm.py") == {"gfexp.world.control"}

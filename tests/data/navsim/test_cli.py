"""`gfexp data navsim`: --help names the folders without importing torch; a missing root or a
missing optional dependency exits 2 with the folder tree or the pip command."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def _run(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "baselines")]), "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)


def test_help_names_the_folders_and_does_not_import_torch():
    res = _run("""
import contextlib, io, json, sys
from gfexp.cli import main
seen = {}
for argv in (["data", "navsim"], ["data", "navsim", "convert"], ["data", "navsim", "fixture"]):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            main([*argv, "--help"])
        except SystemExit as exc:
            assert exc.code == 0
    seen[" ".join(argv)] = {"torch": "torch" in sys.modules, "text": out.getvalue()}
print(json.dumps(seen))
""")
    seen = json.loads(res.stdout.strip().splitlines()[-1])
    assert not any(v["torch"] for v in seen.values()), res.stderr
    text = seen["data navsim"]["text"]
    for needle in ("navsim_logs", "sensor_blobs", "MergedPointCloud", "nuplan-maps-v1.0.json", "map.gpkg",
                   "download_test", "pip install 'gfexp[navsim]'"):
        assert needle in text, needle


def test_a_missing_root_exits_2_with_the_folder_tree(tmp_path):
    res = _run(f"""
import sys
from gfexp.cli import main
sys.exit(main(["data", "navsim", "convert", "--logs", "{tmp_path}/nope", "--sensor-blobs", "{tmp_path}",
               "--maps", "{tmp_path}", "--scene-filter", "{tmp_path}/f.yaml", "--out", "{tmp_path}/out"]))
""")
    assert res.returncode == 2, res.stderr
    assert "data.navsim.logs" in res.stderr and "not found" in res.stderr
    assert "<logs>/<data_split>/<log>.pkl" in res.stderr and "map.gpkg" in res.stderr


def test_a_missing_extra_exits_2_with_the_pip_command(tmp_path):
    res = _run(f"""
import sys
sys.modules["pyogrio"] = None  # as if the navsim extra were not installed
from gfexp.cli import main
sys.exit(main(["data", "navsim", "fixture", "{tmp_path}/fx"]))
""")
    assert res.returncode == 2, res.stderr
    assert "pip install 'gfexp[navsim]'" in res.stderr and "pyogrio" in res.stderr

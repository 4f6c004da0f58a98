"""Issue 12 item 7: the paper's sweeps switch to NAVSIM data with `data.source: navsim` and run
unchanged (validated here on the fixtures: the same runs, each reading the navsim source)."""

from pathlib import Path

import pytest

pytest.importorskip("pyogrio")  # the navsim extra: pip install 'gfexp[navsim]'
pytest.importorskip("pyproj")

from gfexp.data.sources.navsim.fixtures import write_fixture  # noqa: E402
from gfexp.errors import UserError  # noqa: E402
from gfexp.sweep import load_sweep  # noqa: E402

SWEEPS = Path(__file__).parents[3] / "sweeps"
PAPER_TABLES = ("table1_pdms", "table2_epdms", "table4_ablation", "table6_fusion", "appendix_c_gaussians",
                "appendix_c_blocks", "appendix_c_stages", "postproc_smooth", "appendix_official")


@pytest.fixture(scope="module")
def navsim_overrides(tmp_path_factory):
    fx = write_fixture(tmp_path_factory.mktemp("navsim"), scenes=1, seed=0)
    split = f"{{data_split: {fx.split}, scene_filter: {fx.scene_filter}}}"
    block = (f"{{logs: {fx.logs}, sensor_blobs: {fx.sensor_blobs}, maps: {fx.maps}, "
             f"splits: {{train: {split}, val: {split}, test: {split}}}}}")
    return ["data.source=navsim", f"data.navsim={block}"]


@pytest.mark.parametrize("name", PAPER_TABLES)
def test_a_paper_sweep_runs_unchanged_on_navsim_data(name, navsim_overrides):
    synthetic = load_sweep(SWEEPS / f"{name}.yaml")
    navsim = load_sweep(SWEEPS / f"{name}.yaml", overrides=navsim_overrides)
    assert len(navsim.runs) == len(synthetic.runs)
    assert [r.axes for r in navsim.runs] == [r.axes for r in synthetic.runs]  # the same rows and seeds
    for run in navsim.runs:
        assert run.config["data"]["source"] == "navsim" and run.config["data"]["navsim"]["splits"]["test"]
        assert run.config["model"] == next(s.config["model"] for s in synthetic.runs if s.axes == run.axes)
    assert not {r.id for r in navsim.runs} & {r.id for r in synthetic.runs}  # never mixed in one store


def test_a_sweep_on_navsim_with_a_missing_root_names_the_key(navsim_overrides, tmp_path):
    bad = [navsim_overrides[0], navsim_overrides[1].replace("logs: ", f"logs: {tmp_path}/nowhere", 1)]
    with pytest.raises(UserError) as err:
        load_sweep(SWEEPS / "table6_fusion.yaml", overrides=bad)
    assert err.value.key == "data.navsim.logs"

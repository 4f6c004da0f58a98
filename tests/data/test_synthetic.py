"""Generation of synthetic datasets: contract, determinism, cache reuse, resume, clear errors."""

import json
import subprocess
import sys

import pytest

from gfexp.data.contract import Preset
from gfexp.data.dataset import SampleDataset
from gfexp.data.sources.synthetic import GeneratorConfig, dataset_dir, generate
from gfexp.errors import UserError

SMALL = dict(preset="tiny", split="train", scenes=3, seed=3)


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory):
    return generate(GeneratorConfig(**SMALL), tmp_path_factory.mktemp("data"), jobs=2, quiet=True)


def test_generated_samples_meet_the_contract(tiny_dir):
    ds = SampleDataset(tiny_dir)
    assert len(ds) == 6 and len(set(ds.tokens)) == 6
    preset = Preset.get("tiny")
    for i in range(len(ds)):
        feats, targs = ds[i]
        feats.validate(preset)
        targs.validate(preset)
        assert feats.token == targs.token == ds.tokens[i]
        assert 0.0 <= float(feats.camera.min()) and float(feats.camera.max()) <= 1.0
        rec = ds.record(ds.tokens[i])
        assert rec.token == ds.tokens[i]
    # consecutive tokens of one episode are linked for the two-frame comfort metric
    assert ds.record(ds.tokens[1]).prev_token == ds.tokens[0]


def test_same_config_same_bytes_and_folder_reused(tiny_dir, tmp_path):
    again = generate(GeneratorConfig(**SMALL), tmp_path, jobs=1, quiet=True)
    assert again.name == tiny_dir.name
    for token in SampleDataset(tiny_dir).tokens:
        for sub in ("samples", "records"):
            assert (again / sub / f"{token}.npz").read_bytes() == (tiny_dir / sub / f"{token}.npz").read_bytes()
    stamp = (again / "manifest.json").stat().st_mtime_ns
    assert generate(GeneratorConfig(**SMALL), tmp_path, quiet=True) == again
    assert (again / "manifest.json").stat().st_mtime_ns == stamp  # reused, not regenerated


def test_different_seed_or_split_gets_another_folder(tmp_path):
    base = GeneratorConfig(**SMALL)
    names = {dataset_dir(c, tmp_path).name for c in
             (base, base.model_copy(update={"seed": 4}), base.model_copy(update={"split": "val"}))}
    assert len(names) == 3


def test_killed_generation_resumes_only_missing_scenes(tiny_dir, tmp_path):
    folder = generate(GeneratorConfig(**SMALL), tmp_path, jobs=1, quiet=True)
    manifest = json.loads((folder / "manifest.json").read_text())
    # simulate a kill after scene 0 finished: drop the manifest and the later scenes' markers
    (folder / "manifest.json").unlink()
    for marker in sorted((folder / "scenes").iterdir())[1:]:
        marker.unlink()
    kept = folder / "samples" / f"{manifest['tokens'][0]}.npz"
    stamp = kept.stat().st_mtime_ns
    assert generate(GeneratorConfig(**SMALL), tmp_path, jobs=1, quiet=True) == folder
    assert kept.stat().st_mtime_ns == stamp  # scene 0 was not redone
    assert json.loads((folder / "manifest.json").read_text())["tokens"] == manifest["tokens"]


@pytest.mark.parametrize("update, key", [
    ({"scenario_mix": {"flying": 1.0}}, "scenario_mix.flying"),
    ({"world": {"no_such_knob": 1}}, "world.no_such_knob"),
])
def test_bad_generator_config_names_the_key(tmp_path, update, key):
    with pytest.raises(UserError, match=key.replace(".", r"\.")):
        generate(GeneratorConfig(**{**SMALL, **update}), tmp_path, quiet=True)
    assert not any(tmp_path.iterdir())  # nothing written


@pytest.mark.parametrize("argv, key", [
    (["--preset", "huge"], "preset"),
    (["--scenes", "0"], "scenes"),
    (["--split", "dev"], "split"),
    (["--mix", "merge=x"], "scenario_mix.merge"),
])
def test_cli_rejects_bad_input_with_exit_2(tmp_path, argv, key):
    proc = subprocess.run([sys.executable, "-m", "gfexp.cli", "data", "generate", "--out", str(tmp_path), *argv],
                          capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    assert f"key '{key}'" in proc.stderr

"""A damaged dataset (issue 11): a token dropped from or repeated in the manifest, a truncated or
byte-flipped sample or record, a garbage scene marker, flipped anchors. Each is detected by the
hashes the manifest records and the damaged part generated again, or an error names the file."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from gfexp.data.anchors import anchors_file, load_anchors
from gfexp.data.dataset import MANIFEST, SampleDataset, manifest_digest
from gfexp.data.sources.synthetic import GeneratorConfig, generate
from gfexp.errors import UserError

SMALL = dict(preset="tiny", split="train", scenes=3, seed=5)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    return generate(GeneratorConfig(**SMALL), root, jobs=1, quiet=True)


@pytest.fixture
def folder(pristine, tmp_path):
    """A private copy of the pristine dataset, under the same root layout (so generate finds it)."""
    copy = tmp_path / pristine.name
    shutil.copytree(pristine, copy)
    return copy


def _regenerate(folder):
    return generate(GeneratorConfig(**SMALL), folder.parent, jobs=1, quiet=True)


def _manifest(folder) -> dict:
    return json.loads((folder / MANIFEST).read_text())


def _flip(path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("edit", ["drop", "duplicate"])
def test_a_dropped_or_repeated_token_in_the_manifest_is_detected_and_the_manifest_rebuilt(
        edit, folder, pristine, capsys):
    manifest = _manifest(folder)
    tokens = manifest["tokens"]
    manifest["tokens"] = tokens[1:] if edit == "drop" else tokens + tokens[:1]
    (folder / MANIFEST).write_text(json.dumps(manifest))
    assert _regenerate(folder) == folder
    assert "manifest.json: its content does not match its digest" in capsys.readouterr().err
    assert _manifest(folder)["tokens"] == tokens
    assert SampleDataset(folder).tokens == tokens


def test_an_edited_manifest_is_refused_when_opened_directly(folder):
    manifest = _manifest(folder)
    manifest["tokens"] = manifest["tokens"][1:]
    (folder / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="damaged manifest") as info:
        SampleDataset(folder)
    assert info.value.file == str(folder / MANIFEST)


def test_a_truncated_sample_is_generated_again_when_the_dataset_is_opened(folder, pristine, capsys):
    token = _manifest(folder)["tokens"][2]
    path = folder / "samples" / f"{token}.npz"
    with open(path, "r+b") as f:
        f.truncate(100)
    assert _regenerate(folder) == folder
    assert "has a missing or truncated file; generating it again" in capsys.readouterr().err
    assert path.read_bytes() == (pristine / "samples" / f"{token}.npz").read_bytes()


@pytest.mark.parametrize("sub", ["samples", "records"])
def test_a_flipped_byte_is_found_on_read_and_its_scene_generated_again(sub, folder, pristine):
    token = _manifest(folder)["tokens"][3]
    path = folder / sub / f"{token}.npz"
    _flip(path, path.stat().st_size // 2)
    ds = SampleDataset(folder)
    if sub == "samples":
        feats, _ = ds[ds.index_of(token)]
        assert torch.equal(feats.camera, SampleDataset(pristine)[ds.index_of(token)][0].camera)
    else:
        assert ds.record(token).token == token
    assert path.read_bytes() == (pristine / sub / f"{token}.npz").read_bytes()


def test_a_file_that_cannot_be_generated_as_recorded_is_an_error_naming_it(folder):
    manifest = _manifest(folder)
    rel = f"samples/{manifest['tokens'][0]}.npz"
    manifest["files"][rel][0] = "0" * 64  # as if generated elsewhere, with other libraries
    manifest["digest"] = manifest_digest(manifest)
    (folder / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(UserError, match="generated again, but the file differs") as info:
        SampleDataset(folder)[0]
    assert info.value.file == str(folder / rel)


def test_a_garbage_scene_marker_means_that_scene_is_generated_again(folder, pristine):
    (folder / MANIFEST).unlink()
    (folder / "scenes" / "0000001.json").write_bytes(b"\xff{")
    assert _regenerate(folder) == folder
    assert _manifest(folder)["tokens"] == _manifest(pristine)["tokens"]


def test_a_damaged_file_of_an_unhashed_dataset_is_an_error_naming_it(folder):
    manifest = _manifest(folder)
    del manifest["files"], manifest["digest"]  # a folder written before manifests had hashes
    (folder / MANIFEST).write_text(json.dumps(manifest))
    path = folder / "samples" / f"{manifest['tokens'][0]}.npz"
    path.write_bytes(path.read_bytes()[:50])
    with pytest.raises(UserError, match="damaged dataset file") as info:
        SampleDataset(folder)[0]
    assert info.value.file == str(path)


def test_flipped_anchors_are_computed_again_not_read(folder):
    anchors = load_anchors(folder, 2)
    path = folder / anchors_file(2)
    _flip(path, path.stat().st_size - 3)
    assert np.array_equal(load_anchors(folder, 2), anchors)


def test_a_killed_generations_temp_files_are_removed_when_it_resumes(folder, pristine):
    (folder / MANIFEST).unlink()
    stale = folder / "samples" / ".x.npz.999999999.0badc0de.tmp"
    stale.write_bytes(b"half a sample")
    assert _regenerate(folder) == folder
    assert not stale.exists()

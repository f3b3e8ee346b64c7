"""The corpus file: round trips, incremental adds, integrity, and refusing code disguised as data."""

from __future__ import annotations

import hashlib
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from corpus import quat, read_bvh
from corpus.catalog import DESCRIPTOR_NAMES
from corpus.descriptors import DESCRIPTOR_UNITS
from corpus.errors import CorpusError
from corpus.grains import grain_starts, motion_features, prepare_take
from corpus.store import (
    DEFAULT_CORPUS,
    FORMAT_VERSION,
    Corpus,
    ScaleSource,
    add_takes,
    build_corpus,
    read_catalog,
    resolve_corpus,
    take_name,
    write_corpus,
)

DATA = Path(__file__).parent / "data" / "cmu_salsa"
TAKES = [DATA / "61_10_scaled.bvh", DATA / "61_05_scaled.bvh"]
EXTRA = DATA / "61_03_scaled.bvh"


def tiny_models(skeleton, joints):
    """Two small randomly initialized models (scales "8" and "32"); encode is deterministic."""
    import torch

    from corpus.model import GrainModel, preset

    torch.set_num_threads(1)
    joints = [int(j) for j in joints]
    m8 = GrainModel.create(preset("8").replace(joint_indices=joints, hidden=16, dense=16), skeleton, seed=1)
    m32 = GrainModel.create(preset("64").replace(name="32", grain_length=32, hop=8, latent_dim=8, hidden=16,
                                                 dense=16, joint_indices=joints), skeleton, seed=2)
    return [ScaleSource(m8, blob=m8.to_bytes()), ScaleSource(m32, blob=m32.to_bytes())]


@pytest.fixture(scope="module")
def source_take():
    return read_bvh(TAKES[0], fps=60)


@pytest.fixture(scope="module")
def models(source_take):
    return tiny_models(source_take.skeleton, source_take.animated_joints())


@pytest.fixture(scope="module")
def corpus_file(tmp_path_factory, models):
    path = tmp_path_factory.mktemp("corpus") / "small.h5"
    build_corpus(TAKES, path, models, fps=50, source_fps=60)
    return path


@pytest.fixture(scope="module")
def corpus(corpus_file):
    return Corpus.open(corpus_file)


@pytest.fixture
def copy(corpus_file, tmp_path):
    dst = tmp_path / "copy.h5"
    shutil.copy(corpus_file, dst)
    return dst


def prepared(path):
    return prepare_take(read_bvh(path, fps=60), 50)


# --- contents ----------------------------------------------------------------------------

def test_takes_and_scales(corpus):
    assert corpus.take_names == ["61_10", "61_05"]
    assert corpus.fps == 50 and corpus.trim_start == 8
    for t, path in zip(corpus.takes, TAKES):
        m = prepared(path)
        assert t.frames == m.num_frames and t.source_file == path.name and t.source_fps == 60
        assert t.source_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert list(corpus.scales) == ["8", "32"]
    for name, length, hop, dim in (("8", 8, 2, 16), ("32", 32, 8, 8)):
        s = corpus.scale(name)
        assert (s.length, s.hop, s.latent_dim) == (length, hop, dim)
        expected = sum(len(grain_starts(t.frames, length, hop)) for t in corpus.takes)
        assert len(s) == expected and s.descriptors.shape == (expected, len(DESCRIPTOR_NAMES))


def test_features_and_motion_round_trip(corpus):
    m = prepared(TAKES[1])
    f = motion_features(m)
    g = corpus.features("61_05")
    # Joints the take never moves are stored once per take: equal to within the 1e-3 degree
    # tolerance that decides it; everything else is stored exactly.
    assert np.degrees(quat.angle_between(g.rotations, f.rotations)).max() < 2e-3
    for a, b in ((g.root_height, f.root_height), (g.root_velocity, f.root_velocity), (g.yaw_rate, f.yaw_rate)):
        assert np.array_equal(a, b)
    back = corpus.motion("61_05_scaled")
    assert np.array_equal(back.root_positions, m.root_positions)
    assert np.degrees(quat.angle_between(back.rotations, m.rotations)).max() < 2e-3


def test_grain_features_are_what_was_encoded(corpus):
    for name in corpus.scales:
        s = corpus.scale(name)
        ids = np.arange(0, len(s), max(1, len(s) // 40))
        z = corpus.model(name).encode(corpus.grain_features(name, ids))
        assert np.allclose(z, s.latents[ids], atol=1e-5)


def test_animated_pose_positions_are_the_animated_joints_of_every_pose():
    # computed from the animated joints and their ancestors only (on a corpus without the whole
    # FK cached): the same bits as the whole FK
    full = Corpus.open(DEFAULT_CORPUS)
    whole = full.pose_positions()[:, full.animated_joints]
    part = Corpus.open(DEFAULT_CORPUS).animated_pose_positions()
    assert part.flags.c_contiguous and part.dtype == np.float32
    assert np.array_equal(part.view(np.uint32), whole.view(np.uint32))


def test_descriptors_are_stored_with_names_units_and_statistics(corpus, corpus_file):
    s = corpus.scale("8")
    std = corpus.standardized_descriptors("8")
    assert np.allclose(std.mean(axis=0), 0, atol=1e-4) and np.allclose(std.std(axis=0), 1, atol=1e-3)
    with h5py.File(corpus_file, "r") as f:
        ds = f["scales/8/descriptors"]
        assert [n.decode() for n in ds.attrs["names"]] == list(DESCRIPTOR_NAMES)
        assert [u.decode() for u in ds.attrs["units"]] == [DESCRIPTOR_UNITS[n] for n in DESCRIPTOR_NAMES]
    from corpus.descriptors import body_parts, take_descriptors

    m = corpus.motion(0)
    parts = body_parts(corpus.skeleton, corpus.descriptor_joints)
    rows = s.take == 0
    expect = take_descriptors(m, s.start[rows], s.length, parts, corpus.takes[0].floor)
    assert np.allclose(s.descriptors[rows], expect, rtol=1e-5, atol=1e-6)


def test_read_catalog_is_cheap_and_right(corpus_file, corpus):
    cat = read_catalog(corpus_file)
    assert cat.fps == 50 and list(cat.takes) == ["61_10", "61_05"]
    assert cat.takes["61_10"].frames == corpus.takes[0].frames
    assert cat.scales["32"].length == 32 and cat.scales["32"].grains == len(corpus.scale("32"))
    assert cat.descriptors == DESCRIPTOR_NAMES
    code = ("import sys; from corpus.store import read_catalog; c = read_catalog(sys.argv[1]); "
            "assert 'torch' not in sys.modules and 'faiss' not in sys.modules, 'heavy import'; print(len(c.takes))")
    out = subprocess.run([sys.executable, "-c", code, str(corpus_file)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "2"


def test_default_names_the_embedded_corpus(monkeypatch, corpus_file):
    assert resolve_corpus("default") == DEFAULT_CORPUS
    assert DEFAULT_CORPUS.parent.name == "data" and DEFAULT_CORPUS.name == "default.h5"
    assert resolve_corpus("other.h5") == Path("other.h5")
    import corpus.store.paths as paths  # what resolve_corpus reads

    monkeypatch.setattr(paths, "DEFAULT_CORPUS", corpus_file)
    assert read_catalog("default").source == str(corpus_file)
    assert Corpus.open("default").take_names == ["61_10", "61_05"]


def test_take_names_drop_scaled_suffix():
    assert take_name("x/61_03_scaled.bvh") == "61_03"
    assert take_name("61_03.bvh") == "61_03"
    assert take_name("_scaled.bvh") == "_scaled"


def test_index_search_finds_the_grain_itself(corpus):
    s = corpus.scale("8")
    res = corpus.index("8").search(s.latents[17], 4)
    assert res.ids[0] == 17 and res.distances[0] == 0
    res = corpus.index("8", "descriptor").search(corpus.standardized_descriptors("8")[17], 4)
    assert res.ids[0] == 17 and res.distances[0] == 0


def test_rebuild_is_byte_identical(tmp_path, models, corpus_file):
    again = tmp_path / "again.h5"
    build_corpus(TAKES, again, models, fps=50, source_fps=60)
    assert again.read_bytes() == corpus_file.read_bytes()


# --- adding --------------------------------------------------------------------------------

def test_add_encodes_only_new_takes(copy, corpus, monkeypatch):
    from corpus.model import GrainModel

    encoded = []
    real_encode = GrainModel.encode

    def counting_encode(self, grains, *a, **kw):
        encoded.append(len(grains))
        return real_encode(self, grains, *a, **kw)

    monkeypatch.setattr(GrainModel, "encode", counting_encode)
    add_takes(copy, [EXTRA], source_fps=60)
    new = Corpus.open(copy)
    assert new.take_names == ["61_10", "61_05", "61_03"]
    frames = prepared(EXTRA).num_frames
    assert sorted(encoded) == sorted(len(grain_starts(frames, s.length, s.hop)) for s in corpus.scales.values())
    for name, old in corpus.scales.items():
        s = new.scale(name)
        n = len(old)
        assert np.array_equal(s.latents[:n], old.latents) and np.array_equal(s.take[:n], old.take)
        assert np.all(s.take[n:] == 2)
        ids = np.arange(n, len(s), 7)
        assert np.allclose(new.model(name).encode(new.grain_features(name, ids)), s.latents[ids], atol=1e-5)
        assert s.model_blob == old.model_blob
        assert not np.allclose(s.descriptor_mean, old.descriptor_mean)  # statistics follow the corpus


def test_add_refuses_a_different_skeleton(copy, tmp_path):
    text = EXTRA.read_text().replace("JOINT lHand", "JOINT lPaw", 1)
    other = tmp_path / "61_99_scaled.bvh"
    other.write_text(text)
    before = copy.read_bytes()
    with pytest.raises(CorpusError, match="skeleton differs.*lPaw"):
        add_takes(copy, [other], source_fps=60)
    assert copy.read_bytes() == before


def test_add_refuses_duplicates(copy, tmp_path):
    with pytest.raises(CorpusError, match="duplicate take '61_10'"):
        add_takes(copy, [TAKES[0]], source_fps=60)
    renamed = tmp_path / "renamed.bvh"
    shutil.copy(TAKES[0], renamed)
    with pytest.raises(CorpusError, match="same content as take '61_10'"):
        add_takes(copy, [renamed], source_fps=60)


def test_failed_write_leaves_the_old_file(copy, corpus):
    """A failure while the new file is half written: the old one stays, no temporary remains."""
    before = copy.read_bytes()

    def scales():
        yield next(iter(corpus.scales.values()))
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        write_corpus(corpus, copy, scales())
    assert copy.read_bytes() == before
    assert sorted(p.name for p in copy.parent.iterdir()) == ["copy.h5"]


# --- refusing bad files ----------------------------------------------------------------------

class Payload:
    """Unpickling this runs a shell command that creates a marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_pickle_in_place_of_the_model_is_refused(copy, tmp_path):
    marker = tmp_path / "pwned"
    payload = pickle.dumps(Payload(marker))
    with h5py.File(copy, "r+") as f:
        g = f["scales/8"]
        del g["model"]
        g.create_dataset("model", data=np.frombuffer(payload, np.uint8))
        g.attrs["model_sha256"] = np.bytes_(hashlib.sha256(payload).hexdigest().encode())  # a careful forger
    with pytest.raises(CorpusError, match="pickle stream, not safetensors; refusing"):
        Corpus.open(copy)
    assert not marker.exists()
    # Even handed straight to the model loader, the bytes are parsed, never unpickled.
    from corpus.model import GrainModel

    with pytest.raises(CorpusError):
        GrainModel.from_bytes(payload)
    assert not marker.exists()


def test_a_torch_save_archive_is_refused(copy):
    import io

    import torch

    buf = io.BytesIO()
    torch.save({"w": torch.zeros(3)}, buf)
    blob = buf.getvalue()
    with h5py.File(copy, "r+") as f:
        del f["scales/32/model"]
        f["scales/32"].create_dataset("model", data=np.frombuffer(blob, np.uint8))
    with pytest.raises(CorpusError, match="zip archive"):
        Corpus.open(copy)


def test_a_tampered_model_fails_its_checksum(copy):
    with h5py.File(copy, "r+") as f:
        blob = bytearray(f["scales/8/model"][()].tobytes())
        blob[-1] ^= 0xFF  # a weight changed, header intact
        del f["scales/8/model"]
        f["scales/8"].create_dataset("model", data=np.frombuffer(bytes(blob), np.uint8))
    with pytest.raises(CorpusError, match="does not match its sha256"):
        Corpus.open(copy)


def test_newer_format_version_is_refused(copy):
    with h5py.File(copy, "r+") as f:
        f.attrs["format_version"] = np.int64(FORMAT_VERSION + 1)
    for fn in (Corpus.open, read_catalog):
        with pytest.raises(CorpusError, match=f"version {FORMAT_VERSION + 1} is newer"):
            fn(copy)


def test_hdf5_that_is_not_a_corpus(tmp_path):
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(CorpusError, match="not a gdance corpus"):
        Corpus.open(p)


def test_text_file_named_h5(tmp_path):
    p = tmp_path / "notes.h5"
    p.write_text("just some notes\n")
    with pytest.raises(CorpusError, match="not HDF5"):
        Corpus.open(p)


def test_missing_file(tmp_path):
    with pytest.raises(CorpusError, match="not found"):
        Corpus.open(tmp_path / "none.h5")


def test_truncated_file(copy):
    data = copy.read_bytes()
    copy.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorpusError, match="truncated"):
        Corpus.open(copy)


def test_overwritten_bytes_are_detected_everywhere(copy, corpus):
    """Garbage written over the frame data, a model, or the file's metadata: an error, never
    silently different numbers (every chunk and header is checksummed)."""
    with h5py.File(copy, "r") as f:
        targets = [f[n].id.get_chunk_info(0).byte_offset + 100 for n in ("frames/rotations", "scales/8/latents",
                                                                         "scales/32/model", "takes/name")]
    targets += [600, 2000, 4200]  # object headers and group metadata near the start
    original = copy.read_bytes()
    rng = np.random.default_rng(0)
    for off in targets:
        damaged = bytearray(original)
        damaged[off:off + 16] = rng.integers(0, 256, 16, dtype=np.uint8).tobytes()
        copy.write_bytes(bytes(damaged))
        try:
            c = Corpus.open(copy)
        except CorpusError as e:
            assert "damaged" in str(e) or "corrupt" in str(e) or "inconsistent" in str(e), str(e)
            continue
        # Bytes in unused padding may change nothing; then every table must be identical.
        assert np.array_equal(c.rotations, corpus.rotations), off
        for name, s in corpus.scales.items():
            assert np.array_equal(c.scale(name).latents, s.latents) and c.scale(name).model_blob == s.model_blob


def test_model_at_another_frame_rate_is_refused(tmp_path, models):
    with pytest.raises(CorpusError, match="works at 50 fps but the corpus is 60 fps"):
        build_corpus(TAKES[:1], tmp_path / "x.h5", models, fps=60, source_fps=60)
    assert not (tmp_path / "x.h5").exists()


# --- the embedded default corpus -------------------------------------------------------------

REBUILD = ("gdance corpus build tests/data/cmu_salsa tests/data/cmu_salsa_lead --source-fps 60 --fps 50 "
           "--model default -o corpus/data/default.h5")


@pytest.mark.skipif(not DEFAULT_CORPUS.exists(), reason="the embedded default corpus is not built yet")
def test_embedded_default_corpus_is_built_from_the_shipped_takes_and_models():
    """The shipped default.h5 is what its one documented command makes of the current files."""
    from corpus.model import DEFAULT_MODELS
    from corpus.store import read_info

    info = read_info("default")
    assert info["size_bytes"] <= 30_000_000
    assert info["fps"] == 50 and info["trim_start"] == 8
    shas = {t["source_file"]: t["source_sha256"] for t in info["take_list"]}
    files = sorted(DATA.glob("*.bvh")) + sorted((DATA.parent / "cmu_salsa_lead").glob("*.bvh"))
    assert sorted(shas) == sorted(p.name for p in files)
    for p in files:
        assert shas[p.name] == hashlib.sha256(p.read_bytes()).hexdigest(), f"{p.name} changed; rebuild: {REBUILD}"
    models = {n: p for n, p in DEFAULT_MODELS.items() if p.exists()}
    assert sorted(info["scales"]) == sorted(models), f"default models changed; rebuild: {REBUILD}"
    for name, p in models.items():
        assert info["scales"][name]["model_sha256"] == hashlib.sha256(p.read_bytes()).hexdigest(), \
            f"default model {name} changed; rebuild: {REBUILD}"

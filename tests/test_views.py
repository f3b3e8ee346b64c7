"""Latent maps, dimension sweeps and the quality report, on the embedded corpus and real renders.

Known answers: a still pose has zero joint speed and zero foot skating; a pose sliding at a
known speed skates at exactly that speed; a corpus take encoded again, and the reconstruction
score (which replays take 61_01), have novelty ~0; a body pushed below the floor is counted
there and not taken as foot contact; a render with a pop is TOO FAST in the command's verdicts.
Pictures are checked for what they say (PNG, size) and for being in frame (ink inside, none on
the border).
"""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from corpus import quat
from corpus.errors import GdanceError
from corpus.fk import figure_height, fk_motion
from corpus.motion import Motion
from corpus.store import Corpus
from engine.api import load_score
from engine.api import render_result as render
from engine.cli.main import main
from engine.rendering.output import write_output
from engine.views import maps as views
from engine.views import report as rp
from engine.views.encoding import encode_motion

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def corpus() -> Corpus:
    import torch

    torch.set_num_threads(1)
    return Corpus.open("default")


@pytest.fixture(scope="module")
def renders(corpus, tmp_path_factory) -> dict[str, Path]:
    """A 4 s reconstruction of take 61_01 (BVH) and a 4 s duet (.npz), rendered for real."""
    d = tmp_path_factory.mktemp("renders")
    rec = render(load_score(ROOT / "scores" / "reconstruction.gds"), corpus, duration=4)
    duet = render(load_score(ROOT / "scores" / "duet.gds"), corpus, duration=4)
    write_output(d / "rec.bvh", rec.dancers)
    write_output(d / "duet.npz", duet.dancers)
    return {"rec": d / "rec.bvh", "duet": d / "duet.npz"}


def still(corpus: Corpus, frames: int = 20, lift: float = 0.0):
    """Frame 100 of take 61_01 held for ``frames`` frames (raised by ``lift`` units)."""
    m = corpus.motion("61_01")
    idx = np.full(frames, 100)
    pos = m.root_positions[idx].copy()
    pos[:, 1] += lift
    return m.copy(root_positions=pos, rotations=m.rotations[idx].copy())


def ink(rgb: np.ndarray) -> np.ndarray:
    """Pixels that are not (near) white background."""
    return rgb.astype(int).min(axis=-1) < 235


def check_png(path: Path, min_size=(400, 300)) -> np.ndarray:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    im = Image.open(path)
    assert im.format == "PNG"
    assert im.size[0] >= min_size[0] and im.size[1] >= min_size[1]
    rgb = np.asarray(im.convert("RGB"))
    mask = ink(rgb)
    assert mask[5:-5, 5:-5].sum() > 2000  # something drawn inside
    border = np.concatenate([mask[:3].ravel(), mask[-3:].ravel(), mask[:, :3].ravel(), mask[:, -3:].ravel()])
    assert not border.any(), "drawing touches the image border"
    return rgb


# --- the numbers: known answers -----------------------------------------------------------
def test_foot_joints_are_found_by_name():
    assert rp.foot_joints(["hip", "lThigh", "lFoot", "rFoot"]).tolist() == [2, 3]
    assert rp.foot_joints(["a:Hips", "a:LeftFoot", "a:LeftToeBase", "a:RightFoot"]).tolist() == [1, 3]  # feet, not toes
    assert rp.foot_joints(["Hips", "LeftToe", "RightToe_End"]).tolist() == [1, 2]
    assert rp.foot_joints(["hip", "head"]).size == 0


def test_a_still_pose_has_zero_speed_and_zero_skating(corpus):
    m = still(corpus)
    pos = fk_motion(m)
    h = figure_height(corpus.skeleton)
    sp = rp.joint_speeds(pos, m.fps, h)
    assert sp.shape == (19, corpus.skeleton.num_joints)
    assert np.abs(sp).max() < 1e-4
    assert all(abs(v) < 1e-4 for v in rp.speed_percentiles(sp).values())
    sk = rp.foot_skating(pos, rp.foot_joints(corpus.skeleton.names), m.fps, h)
    assert sk.contact_fraction >= 0.5  # the lower foot is on the floor on every step
    assert sk.mean < 1e-4 and sk.max < 1e-4


def test_a_sliding_pose_skates_at_its_speed_and_a_lifted_one_does_not(corpus):
    m = still(corpus, frames=30)
    h = figure_height(corpus.skeleton)
    v = 0.6  # units per second along x
    pos = m.root_positions.copy()
    pos[:, 0] += v * np.arange(30) / m.fps
    slide = fk_motion(m.copy(root_positions=pos))
    feet = rp.foot_joints(corpus.skeleton.names)
    sk = rp.foot_skating(slide, feet, m.fps, h)
    assert sk.mean == pytest.approx(v / h, rel=1e-4)
    assert rp.speed_percentiles(rp.joint_speeds(slide, m.fps, h))[50.0] == pytest.approx(v / h, rel=1e-4)
    floor = float(slide[:, feet, 1].min())
    lifted = fk_motion(still(corpus, frames=30, lift=0.2))
    sk = rp.foot_skating(lifted, feet, m.fps, h, floor=floor)
    assert sk.contact_fraction == 0 and sk.mean == 0


def test_a_body_below_the_floor_is_counted_and_is_not_foot_contact(corpus):
    h = figure_height(corpus.skeleton)
    feet = rp.foot_joints(corpus.skeleton.names)
    m = still(corpus, frames=20)
    pos = fk_motion(m)
    on_floor = float(pos[:, feet, 1].min())
    assert on_floor > 0 and rp.floor_penetration(pos, h, corpus.skeleton.names).frames == 0
    sunk = pos.copy()
    sunk[10:, :, 1] -= on_floor + 0.05 * h  # the last 10 frames: the feet 5 % of the figure under the floor
    fl = rp.floor_penetration(sunk, h, corpus.skeleton.names)
    assert fl.frames == 10 and fl.fraction == 0.5 and fl.below[10:].all() and not fl.below[:10].any()
    assert fl.depth == pytest.approx(0.05, abs=1e-6) and set(fl.joints[:2]) == {"lFoot", "rFoot"}
    sk = rp.foot_skating(sunk, feet, m.fps, h)
    assert sk.floor == pytest.approx(on_floor)  # the floor is where the feet stand, not the sunk ones
    assert not sk.contact[9:].any() and sk.contact[:9].any()
    # within the tolerance a joint is on the floor, not in it
    grazing = pos.copy()
    grazing[..., 1] -= on_floor + 0.5 * rp.PENETRATION_TOLERANCE * h
    assert rp.floor_penetration(grazing, h).frames == 0
    assert rp.foot_skating(grazing, feet, m.fps, h).contact_fraction >= 0.5


def test_speed_percentiles_of_known_values():
    p = rp.speed_percentiles(np.arange(101.0).reshape(1, -1), (50, 90, 100))
    assert p == {50.0: 50.0, 90.0: 90.0, 100.0: 100.0}


def test_nearest_distances_exact_and_indexed_agree(corpus):
    s = corpus.scale("8")
    rng = np.random.default_rng(3)
    q = s.latents[rng.choice(len(s), 50)] + rng.normal(0, 0.3, (50, s.latent_dim)).astype(np.float32)
    exact = rp.nearest_distances(q, s.latents)
    assert np.allclose(exact, rp.nearest_distances(q, index=corpus.index("8")), atol=1e-4)
    brute = np.linalg.norm(q[:, None].astype(np.float64) - s.latents[None], axis=-1).min(axis=1)
    assert np.allclose(exact, brute, atol=1e-4)
    assert rp.nearest_distances(s.latents[:20], s.latents).max() < 1e-3


def test_a_corpus_take_encoded_again_has_novelty_zero(corpus):
    z, times = encode_motion(corpus, corpus.motion("61_01"), "64")
    s = corpus.scale("64")
    stored = s.latents[s.take == corpus.take_index("61_01")]
    assert z.shape == stored.shape
    # The default models refine encodings (corpus/refine.py): the take read back through a
    # Motion differs from the stored frames in the last bits, and refinement (50 steps at this
    # scale) moves a code along directions that barely change the decoded grain: measured, one
    # grain by 0.27 (4.4 % of the median distance between consecutive grains of a take, 6.1
    # here; its decoded grain moves by 0.14 deg on average, 1.8 deg at most), the rest by
    # under 0.04.
    hop = np.median(np.linalg.norm(np.diff(stored, axis=0), axis=1))
    assert np.abs(z - stored).max() < 0.05 * hop
    assert rp.nearest_distances(z, index=corpus.index("64")).max() < 0.05 * hop
    assert np.allclose(times, s.start[s.take == 0] / corpus.fps)


def test_reconstruction_render_has_novelty_near_zero_and_a_duet_does_not(corpus, renders):
    rec = rp.build_report(renders["rec"], corpus, "8")
    duet = rp.build_report(renders["duet"], corpus, "8")
    (d,) = rec.dancers
    assert d.novelty.size > 50
    # After the score's fade-in the replayed grains are the corpus's own: re-encoded (with the
    # default models' refinement, see above) they land within a few % of a hop of themselves.
    assert np.median(d.novelty) < 0.05 * rec.novelty_reference
    assert np.mean(d.novelty < 0.15 * rec.novelty_reference) > 0.9
    for dd in duet.dancers:
        assert np.median(dd.novelty) > 0.3 * duet.novelty_reference  # decoded, offset: new movement
    # Seams: the replay moves like the recording.
    assert d.speed[99.9] < 1.5 * rec.corpus_speed[99.9]
    # Its verdicts: a replay, nothing too fast, no skating beyond the corpus's, on the floor.
    assert [v.status for v in d.verdicts] == ["OK", "OK", "OK", "REPLAY"] and d.ok and rec.ok
    assert rec.reference.encoding == "plain" and rec.reference.floor.frames == 0
    assert 1.0 < rec.reference.between_takes / rec.novelty_reference < 10.0  # other takes lie a few hops away


def test_the_corpus_figures_are_kept_beside_the_corpus_and_read_back(tmp_path, monkeypatch):
    copy = tmp_path / "c.h5"
    shutil.copyfile(ROOT / "corpus" / "data" / "default.h5", copy)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    first = rp.corpus_reference(Corpus.open(copy), "64")
    assert len(list(tmp_path.glob(".c.h5.report-v*.npz"))) == 1
    from corpus.model import GrainModel

    def no_encoding(*a, **k):
        raise AssertionError("the corpus was encoded again")

    monkeypatch.setattr(GrainModel, "encode", no_encoding)
    again = rp.corpus_reference(Corpus.open(copy), "64")
    assert np.array_equal(first.latents, again.latents) and again.between_takes == first.between_takes
    assert again.hop == first.hop and again.speed == first.speed
    # the plain encoder's codes are near the stored (refined) ones: a fraction of a hop
    stored = Corpus.open(copy).scale("64").latents
    assert np.median(np.linalg.norm(first.latents - stored, axis=1)) < 0.3 * first.hop
    # a folder that cannot be written: the user cache folder instead
    ro = tmp_path / "ro"
    ro.mkdir()
    shutil.copyfile(copy, ro / "c.h5")
    ro.chmod(0o555)
    try:
        monkeypatch.undo()
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
        rp.corpus_reference(Corpus.open(ro / "c.h5"), "64")
        if not list(ro.glob(".c.h5.report-*")):  # root writes anywhere; elsewhere the cache folder is used
            assert list((tmp_path / "cache" / "gdance").glob("c.h5.report-v*.npz"))
    finally:
        ro.chmod(0o755)


# --- pictures -----------------------------------------------------------------------------
def test_map_with_a_render_is_a_png_in_frame_and_deterministic(corpus, renders, tmp_path):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    info = views.render_map(corpus, a, "8", method="pca", render_path=renders["duet"], width=1000, height=720)
    assert info["grains"] == len(corpus.scale("8"))
    assert set(info["rendered"]) == {"lead", "follow"} and all(k > 50 for k in info["rendered"].values())
    rgb = check_png(a, (1000, 720))
    assert rgb.shape[:2] == (720, 1000)
    # the highlighted render is drawn: black and magenta pixels of the render colours
    assert (np.abs(rgb.astype(int) - [0x11, 0x11, 0x11]).max(axis=-1) < 20).sum() > 200
    assert (np.abs(rgb.astype(int) - [0xE6, 0x00, 0x7E]).max(axis=-1) < 30).sum() > 200
    views.render_map(corpus, b, "8", method="pca", render_path=renders["duet"], width=1000, height=720)
    assert a.read_bytes() == b.read_bytes()


def test_map_coloured_by_a_descriptor(corpus, renders, tmp_path):
    out = tmp_path / "m.png"
    views.render_map(corpus, out, "64", method="pca", color="speed_mean", render_path=renders["rec"],
                     width=640, height=480)
    rgb = check_png(out, (640, 480))
    # viridis yellow and purple ends both appear
    assert (np.abs(rgb.astype(int) - [253, 231, 37]).max(axis=-1) < 40).any()
    assert (np.abs(rgb.astype(int) - [68, 1, 84]).max(axis=-1) < 40).any()


def test_pca_axes_are_the_principal_directions():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 4)) * [5.0, 2.0, 0.5, 0.1]
    _mean, axes, share = views.pca_fit(x)
    assert np.allclose(np.abs(axes[0]), [1, 0, 0, 0], atol=0.05)
    assert np.allclose(np.abs(axes[1]), [0, 1, 0, 0], atol=0.05)
    assert share[0] > share[1] > 0.1
    assert (axes[np.arange(2), np.abs(axes).argmax(axis=1)] > 0).all()


def test_tsne_without_scikit_learn_falls_back_to_pca(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "sklearn", None)
    monkeypatch.setitem(sys.modules, "sklearn.manifold", None)
    x = np.random.default_rng(1).normal(size=(40, 3))
    xy, extra, used, _ = views.project_2d(x, [x[:5]], "tsne")
    assert used == "pca" and "scikit-learn" in capsys.readouterr().err
    assert np.allclose(extra[0], xy[:5])


def test_umap_without_umap_learn_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "umap", None)
    with pytest.raises(GdanceError, match="umap-learn"):
        views.project_2d(np.zeros((10, 3)), [], "umap")


def test_sweep_moves_one_dimension_per_row():
    z = views.sweep_latents(np.arange(4.0), [0, 2], np.array([-1.0, 0.0, 1.0]), np.array([1.0, 1.0, 0.5, 1.0]))
    assert z.shape == (2, 3, 4)
    assert np.allclose(z[0, :, 0], [-1, 0, 1]) and np.allclose(z[1, :, 2], [1.5, 2, 2.5])
    assert np.allclose(z[:, 1], np.arange(4.0))  # the centre step is the centre
    assert np.allclose(z[0, :, 1:], np.arange(1.0, 4.0)) and np.allclose(z[1, :, [0, 1, 3]].T, [0, 1, 3])


def test_vary_draws_a_row_per_dimension_red_centre_blue_offsets(corpus, tmp_path):
    out = tmp_path / "vary.png"
    info = views.render_vary(corpus, out, "61_03", 10.0, "0-2", steps=5, spread=2.0, scale="8", width=1000)
    assert info["dims"] == [0, 1, 2]
    rgb = check_png(out, (1000, 300)).astype(int)
    red = np.abs(rgb - [0xD1, 0x34, 0x4B]).max(axis=-1) < 40
    blue = np.abs(rgb - [0x1F, 0x5F, 0xA8]).max(axis=-1) < 40
    assert red.sum() > 300 and blue.sum() > 4 * red.sum() * 0.8  # 4 offsets per centre
    # red poses sit in one column (the middle one), one per row
    cols = np.nonzero(red[80:].any(axis=0))[0]
    assert 0.35 * rgb.shape[1] < cols.mean() < 0.65 * rgb.shape[1]
    rows_with_red = np.nonzero(red.any(axis=1))[0]
    assert rows_with_red.max() - rows_with_red.min() > 0.5 * rgb.shape[0]


def test_vary_poses_change_along_the_sweep(corpus):
    s = corpus.scale("8")
    gid = corpus.grain_at("8", "61_03", 10.0)
    z = views.sweep_latents(s.latents[gid], [0], np.array([-2.0, 0.0, 2.0]), s.latents.std(axis=0))[0]
    g = corpus.model("8").decode(z)
    ang = quat.angle_between(g.rotations[0, 4], g.rotations[2, 4])
    assert np.degrees(ang).max() > 5  # the extremes differ visibly


# --- the report and the command line ------------------------------------------------------
def test_report_html_embeds_the_figures_and_the_numbers(corpus, renders, tmp_path):
    out = tmp_path / "report.html"
    assert main(["report", str(renders["duet"]), "--corpus", "default", "-o", str(out)]) == 0
    text = out.read_text()
    assert text.startswith("<!DOCTYPE html>") and "src=\"http" not in text
    uris = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(uris) == 5
    assert "Joint speed over time" in text and 'id="verdicts"' in text and 'id="floor"' in text
    for u in uris:
        im = Image.open(io.BytesIO(base64.b64decode(u)))
        assert im.format == "PNG" and im.size[0] >= 400 and im.size[1] >= 300
    rep = rp.build_report(renders["duet"], corpus)
    for d in rep.dancers:
        assert f"<td>{d.name}</td>" in text
        assert f"<td>{rp._fmt(d.speed[99.9])}</td>" in text
        assert f"<td>{rp._fmt(d.skating.mean)}</td>" in text
        assert f"<td>{rp._fmt(float(np.median(d.novelty)))}</td>" in text
    assert f"<td>{rp._fmt(rep.corpus_speed[99.9])}</td>" in text
    assert "Not recorded" in text  # lookup/decode shares are not in an .npz
    for d in rep.dancers:
        for v in d.verdicts:
            assert v.text.replace("'", "&#x27;") in text


def popping(corpus) -> Motion:
    """Four seconds of take 61_01 whose root jumps 0.4 units sideways at 2 s and sinks 0.3 units
    into the floor from 3 s to 3.2 s."""
    m = corpus.motion("61_01")
    pos = m.root_positions[:200].copy()
    pos[100:, 0] += 0.4
    pos[150:160, 1] -= 0.3
    return m.copy(root_positions=pos, rotations=m.rotations[:200].copy(), name="popper")


def test_report_verdicts_say_too_fast_and_below_floor_where_the_render_pops(corpus, tmp_path, capsys):
    path = tmp_path / "pop.bvh"
    write_output(path, {"popper": popping(corpus)})
    assert main(["report", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    (d,) = out["dancers"]
    status = {v["measure"]: v["status"] for v in d["verdicts"]}
    assert status["speed"] == "TOO FAST" and status["floor"] == "BELOW FLOOR" and not d["ok"] and not out["ok"]
    assert d["floor"]["frames"] == 10 and d["floor"]["depth"] > 0.1
    speed = next(v for v in d["verdicts"] if v["measure"] == "speed")
    assert speed["value"] > speed["limit"] == pytest.approx(1.5 * out["corpus_reference"]["joint_speed"]["p99.9"])
    assert out["corpus_reference"]["floor"]["frames"] == 0 and out["corpus_reference"]["novelty_encoding"] == "plain"
    # the printed summary says the same, a line per measure
    html_out = tmp_path / "pop.html"
    assert main(["report", str(path), "-o", str(html_out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "popper: TOO FAST, BELOW FLOOR"
    p999 = out["corpus_reference"]["joint_speed"]["p99.9"]
    assert lines[1].startswith("  joint speed p99.9 ") and f"TOO FAST (corpus {p999:.3g}; limit 1.5x)" in lines[1]
    assert lines[3].startswith("  floor: 10 frames below (5.0%)") and "BELOW FLOOR" in lines[3]
    # the pop is where it happens: the fastest joint per frame peaks at the jump (frame step 99 -> 100)
    rep = rp.build_report(path, corpus)
    fastest = rep.dancers[0].speeds.max(axis=1)
    assert int(fastest.argmax()) == 99 and fastest[99] > 1.5 * rep.corpus_speed[99.9]


def test_cli_map_and_vary(tmp_path, capsys):
    m, v = tmp_path / "map.png", tmp_path / "vary.png"
    assert main(["corpus", "map", "default", "--scale", "64", "--method", "pca", "--width", "800", "--height",
                 "600", "-o", str(m)]) == 0
    check_png(m, (800, 600))
    assert main(["corpus", "vary", "default", "--take", "61_05@0:12", "--dims", "1,3", "--steps", "3",
                 "--scale", "64", "-o", str(v)]) == 0
    check_png(v)
    assert "dimensions 1, 3 x 3 steps" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["corpus", "vary", "default", "--take", "61_03@10", "--dims", "0-99", "-o", "x.png"], "outside 0..15"),
    (["corpus", "vary", "default", "--take", "61_03@10", "--steps", "4", "-o", "x.png"], "odd"),
    (["corpus", "vary", "default", "--take", "61_03", "-o", "x.png"], "TAKE@TIME"),
    (["corpus", "vary", "default", "--take", "nope@1", "-o", "x.png"], "no take named"),
    (["corpus", "map", "default", "--color", "loudness", "-o", "x.png"], "descriptor"),
    (["corpus", "map", "default", "-o", "x.jpg"], ".png"),
    (["report", "missing.bvh", "-o", "r.html"], "not found"),
    (["report", "x.bvh", "-o", "r.pdf"], ".html"),
    (["report", "x.bvh"], "--json"),
])
def test_cli_mistakes_are_one_line(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) != 0
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_tsne_is_deterministic_given_a_seed_and_embeds_extra_points_with_the_corpus():
    pytest.importorskip("sklearn")
    rng = np.random.default_rng(2)
    x = np.concatenate([rng.normal(0, 1, (30, 4)), rng.normal(8, 1, (30, 4))])
    a = views.project_2d(x, [x[:3] + 0.01], "tsne", seed=4, quiet=True)
    b = views.project_2d(x, [x[:3] + 0.01], "tsne", seed=4, quiet=True)
    assert a[2] == "tsne" and np.array_equal(a[0], b[0]) and np.array_equal(a[1][0], b[1][0])
    # the two clusters stay apart; the extra points land beside the grains they copy
    gap = np.linalg.norm(a[0][:30].mean(0) - a[0][30:].mean(0))
    assert np.linalg.norm(a[1][0] - a[0][:3], axis=1).max() < 0.5 * gap

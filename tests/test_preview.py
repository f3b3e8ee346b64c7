"""Stick-figure previews: dancers found, camera keeps them in frame, files are what they say."""

from __future__ import annotations

from pathlib import Path

import imageio_ffmpeg  # a test dependency (pyproject [test]), like matplotlib and its Pillow
import numpy as np
import pytest
from PIL import Image

from corpus import quat, read_bvh, write_bvh
from corpus.errors import GdanceError
from corpus.motion import EndSite, Motion, Skeleton
from engine.views import canvas, figures, video
from engine.views import preview as pv
from engine.cli.main import main

DATA = Path(__file__).parent / "data" / "cmu_salsa"


def duet_motion(takes: list[Motion], names: list[str], offsets: list[tuple[float, float, float]]) -> Motion:
    """A multi-dancer motion laid out like a gdance render: a static root ``world`` (no
    channels) with one subtree per take, joints renamed ``<name>:<joint>``, each take's root
    moved by its offset. Frames: the shortest take's."""
    f = min(m.num_frames for m in takes)
    names_, parents, offs, chans, ends = ["world"], [-1], [(0.0, 0.0, 0.0)], [()], []
    rots, trans = [quat.identity((f, 1))], [np.zeros((f, 1, 3), np.float32)]
    for m, name, off in zip(takes, names, offsets):
        s, base = m.skeleton, len(names_)
        names_ += [f"{name}:{j}" for j in s.names]
        parents += [0 if p < 0 else int(p) + base for p in s.parents]
        offs += [tuple(o) for o in s.offsets]
        chans += list(s.channels)
        ends += [EndSite(e.parent + base, e.offset) for e in s.end_sites]
        rots.append(m.rotations[:f])
        t = m.local_translations()[:f].copy()
        t[:, 0] += np.asarray(off, np.float32)
        trans.append(t)
    skel = Skeleton(tuple(names_), np.array(parents), np.array(offs, np.float32), tuple(chans), tuple(ends))
    return Motion(skel, takes[0].fps, np.zeros((f, 3), np.float32), np.concatenate(rots, 1),
                  np.concatenate(trans, 1), name="duet")


@pytest.fixture(scope="module")
def take() -> Motion:
    return read_bvh(DATA / "61_09_scaled.bvh", fps=60)


@pytest.fixture(scope="module")
def duet_file(tmp_path_factory) -> Path:
    """A two-dancer BVH file built from two real takes, 12 s long."""
    a = read_bvh(DATA / "61_01_scaled.bvh", fps=60).slice(0, 720)
    b = read_bvh(DATA / "61_05_scaled.bvh", fps=60).slice(0, 720)
    path = tmp_path_factory.mktemp("duet") / "duet.bvh"
    write_bvh(duet_motion([a, b], ["lead", "follow"], [(0, 0, 0), (1.2, 0, 0)]), path)
    return path


def figure_mask(rgb: np.ndarray) -> np.ndarray:
    """Pixels of a dancer's colour: saturated, where background, grid, shadow and text are
    grey."""
    rgb = rgb.astype(np.int16)
    return (rgb.max(axis=-1) - rgb.min(axis=-1)) > 60


def touches_border(mask: np.ndarray, px: int = 2) -> bool:
    return bool(mask[:px].any() or mask[-px:].any() or mask[:, :px].any() or mask[:, -px:].any())


def decode(path: Path) -> list[np.ndarray]:
    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    return [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in gen]


# --- dancers --------------------------------------------------------------------------------
def test_a_take_is_one_dancer_named_after_the_file(take):
    (d,) = figures.find_dancers(take.skeleton, take.name)
    assert d.name == "61_09_scaled"
    assert np.array_equal(d.joints, np.arange(take.skeleton.num_joints))
    assert len(figures.bone_segments(take.skeleton, d)) == take.skeleton.num_joints - 1 + len(take.skeleton.end_sites)


def test_a_two_dancer_file_splits_into_its_takes(duet_file):
    m = read_bvh(duet_file)
    lead, follow = figures.find_dancers(m.skeleton, m.name)
    assert (lead.name, follow.name) == ("lead", "follow")
    assert 0 not in lead.joints and 0 not in follow.joints  # the shared root is nobody's
    assert len(lead.joints) == len(follow.joints) == 43
    assert all(m.skeleton.names[j].startswith("follow:") for j in follow.joints)
    # The split's points are the original takes' points (the follower moved 1.2 along x).
    pts = figures.figure_points(m)
    b = read_bvh(DATA / "61_05_scaled.bvh", fps=60).slice(0, 720)
    want = figures.figure_points(b) + np.array([1.2, 0, 0], np.float32)
    got = pts[:, np.concatenate([follow.joints, 1 + 2 * 43 + 14 + np.arange(14)])]
    assert np.abs(got - want).max() < 1e-3


def test_position_channels_inside_a_dancer_do_not_make_a_second_dancer(take):
    chans = list(take.skeleton.channels)
    chans[3] = ("Xposition", "Yposition", "Zposition") + chans[3]  # the neck carries positions too
    dancers = figures.find_dancers(take.skeleton.with_channels(tuple(chans)))
    assert len(dancers) == 1 and len(dancers[0].joints) == take.skeleton.num_joints


def test_a_skeleton_without_position_channels_is_one_dancer(take):
    chans = tuple(tuple(c for c in ch if c.endswith("rotation")) for ch in take.skeleton.channels)
    (d,) = figures.find_dancers(take.skeleton.with_channels(chans), "x")
    assert d.name == "x" and len(d.joints) == take.skeleton.num_joints


# --- camera ---------------------------------------------------------------------------------
def test_camera_keeps_every_point_in_view_and_moves_smoothly(take):
    xy = figures.project(figures.figure_points(take.slice(0, 1200)), 20.0, 20.0)
    aspect = 16 / 9
    center, half = figures.frame_camera(xy, aspect, take.fps, min_half_height=0.5)
    dx = np.abs(xy[..., 0] - center[:, None, 0]).max(axis=1)
    dy = np.abs(xy[..., 1] - center[:, None, 1]).max(axis=1)
    assert np.all(dx <= half * aspect + 1e-9) and np.all(dy <= half + 1e-9)
    assert half.min() >= 0.5
    raw = (xy.min(axis=1) + xy.max(axis=1)) / 2

    def accel(c: np.ndarray) -> float:
        return float(np.abs(np.diff(c, 2, axis=0)).max())

    assert accel(center) < accel(raw) / 10  # an arm flung out does not jerk the camera
    assert np.ptp(center[:, 0]) > 1.0  # ...but it follows the dancer across the room


# --- videos ---------------------------------------------------------------------------------
def test_mp4_of_a_duet_shows_both_dancers_in_every_frame(duet_file, tmp_path):
    out = tmp_path / "duet.mp4"
    m = read_bvh(duet_file)
    r = pv.preview(m, out, fps=10, start=2.0, end=4.0, width=320, height=180, progress=False)
    data = out.read_bytes()
    assert data[4:8] == b"ftyp" and b"moov" in data
    frames = decode(out)
    assert len(frames) == r.frames == 21
    assert imageio_ffmpeg.count_frames_and_secs(str(out))[0] == 21
    assert frames[0].shape == (180, 320, 3)
    for rgb in frames:
        c = rgb.astype(np.int16)
        blue = (c[..., 2] - c[..., 0] > 60) & figure_mask(rgb)
        red = (c[..., 0] - c[..., 2] > 60) & figure_mask(rgb)
        assert blue.sum() > 100 and red.sum() > 100  # both dancers drawn
        assert not touches_border(figure_mask(rgb))
    assert not list(tmp_path.glob(".*"))  # no temporary file left


def test_a_travelling_dancer_stays_in_frame(tmp_path):
    take = read_bvh(DATA / "61_05_scaled.bvh", fps=60)
    # The 5 s of the take in which the root travels farthest across the screen.
    win = int(5 * take.fps)
    screen_x = figures.project(take.root_positions, figures.DEFAULT_AZIMUTH, 20.0)[:, 0]
    travel = np.ptp(np.lib.stride_tricks.sliding_window_view(screen_x, win + 1), axis=1)
    s = int(np.argmax(travel))
    assert travel[s] > 1.8  # metres, more than a body height
    out = tmp_path / "walk.mp4"
    pv.preview(take, out, fps=8, start=s / take.fps, end=(s + win) / take.fps, width=320, height=180,
               elevation=20, progress=False)
    frames = decode(out)
    assert len(frames) == 41
    heights, centres = [], []
    for rgb in frames:
        mask = figure_mask(rgb)
        assert mask.sum() > 100
        assert not touches_border(mask)
        ys, xs = np.nonzero(mask)
        heights.append(ys.max() - ys.min())
        centres.append(xs.mean())
    # The camera frames the dancer (it does not just show the whole room)...
    body_px = float(np.median(heights))
    assert body_px > 0.45 * 180
    # ...and follows it: a fixed camera at this zoom would move the figure by the travel in
    # pixels; on screen it moves far less.
    travel_px = travel[s] / 1.45 * body_px
    assert travel_px > 0.5 * 320
    assert np.ptp(centres) < 0.25 * travel_px


def test_gif_plays_at_whole_centiseconds(take, tmp_path):
    out = tmp_path / "clip.gif"
    r = pv.preview(take, out, start=10, end=10.5, width=200, progress=False)
    assert r.fps == 50.0  # 60 fps does not fit GIF's centisecond delays
    with Image.open(out) as im:
        assert im.format == "GIF" and im.size == (200, 112)
        assert im.n_frames == r.frames == 26
        assert im.info["duration"] == 20
        im.seek(5)
        rgb = np.asarray(im.convert("RGB"))
    assert figure_mask(rgb).sum() > 50 and not touches_border(figure_mask(rgb))


def test_a_failed_render_leaves_no_file(take, tmp_path, monkeypatch):
    calls = {"n": 0}
    real = canvas.canvas_rgba

    def failing(*a):
        calls["n"] += 1
        if calls["n"] > 4:
            raise RuntimeError("disk on fire")
        return real(*a)

    monkeypatch.setattr(video, "canvas_rgba", failing)
    out = tmp_path / "x.mp4"
    with pytest.raises(RuntimeError):
        pv.preview(take, out, fps=10, start=1, end=3, width=160, height=90, progress=False)
    assert list(tmp_path.iterdir()) == []


# --- contact sheet --------------------------------------------------------------------------
def test_png_contact_sheet_of_a_duet(duet_file, tmp_path):
    out = tmp_path / "sheet.png"
    assert main(["preview", str(duet_file), "-o", str(out), "--every", "60", "--start", "0", "--end", "9.99",
                 "--columns", "5", "--width", "1000"]) == 0
    with Image.open(out) as im:
        assert im.format == "PNG"
        assert im.size[0] == 1000 and im.size[1] >= 300
        rgb = np.asarray(im.convert("RGB"))
    mask = figure_mask(rgb)
    assert not touches_border(mask)
    # 10 poses in 5 columns: two rows of figures, five figure groups across each row.
    rows = np.nonzero(mask.any(axis=1))[0]
    gaps = np.nonzero(np.diff(rows) > 10)[0]
    assert len(gaps) >= 2  # the legend line, pose rows separated by white space, the stage from above
    band = mask[rows[gaps[-2] + 1]:rows[gaps[-1]] + 1]  # the last row of poses, above the stage
    cols = np.nonzero(band.any(axis=0))[0]
    assert 5 <= 1 + np.count_nonzero(np.diff(cols) > 8) <= 10


def test_contact_sheet_pose_count_and_size(take, tmp_path):
    out = tmp_path / "s.png"
    r = pv.preview(take, out, every=30, start=0, end=5, columns=4, width=600)
    assert r.frames == 11  # frames 0, 30, ..., 300
    with Image.open(out) as im:
        assert im.size == (600, r.height) and r.height >= 300


# --- errors ---------------------------------------------------------------------------------
def test_unknown_extension_is_one_clear_error(take, tmp_path, capsys):
    with pytest.raises(GdanceError, match=r"\.mp4, \.gif or \.png"):
        pv.preview(take, tmp_path / "out.avi")
    assert main(["preview", str(DATA / "61_01_scaled.bvh"), "-o", str(tmp_path / "o.avi")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ".avi" in err[0]


def test_missing_and_broken_files_are_one_clear_error(tmp_path, capsys):
    assert main(["preview", str(tmp_path / "nope.bvh"), "-o", str(tmp_path / "o.png")]) == 1
    assert "nope.bvh: file not found" in capsys.readouterr().err
    broken = tmp_path / "broken.bvh"
    text = (DATA / "61_01_scaled.bvh").read_text().splitlines()
    broken.write_text("\n".join(text[:-3] + ["1 2 3"]) + "\n")
    assert main(["preview", str(broken), "-o", str(tmp_path / "o.png")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"broken.bvh:{len(text) - 2}:" in err[0]
    assert not (tmp_path / "o.png").exists()


@pytest.mark.parametrize("kwargs, message", [
    (dict(end=99.0), "past the end"),
    (dict(start=5.0, end=4.0), "before --start"),
    (dict(fps=0), "--fps"),
    (dict(width=10), "--width"),
    (dict(every=0, fps=None), "--every"),
])
def test_bad_options_are_user_errors(take, tmp_path, kwargs, message):
    suffix = ".png" if "every" in kwargs else ".mp4"
    with pytest.raises(GdanceError, match=message):
        pv.preview(take, tmp_path / f"o{suffix}", progress=False, **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_options_that_do_not_fit_the_output_are_user_errors(take, tmp_path):
    with pytest.raises(GdanceError, match="--fps applies to videos"):
        pv.preview(take, tmp_path / "o.png", fps=10)
    with pytest.raises(GdanceError, match="--every applies to a .png"):
        pv.preview(take, tmp_path / "o.mp4", every=10, progress=False)
    with pytest.raises(GdanceError, match="output folder does not exist"):
        pv.preview(take, tmp_path / "missing" / "o.png")
    assert list(tmp_path.iterdir()) == []


def test_the_sheet_shows_the_stage_from_above_so_travel_is_seen(tmp_path):
    """A dancer whose spot ramps from x = -1 to 1 draws a hip path across the stage strip; the
    same dancer held in place draws a short one."""
    import engine
    from engine.views.figures import DANCER_COLORS

    spans = {}
    for name, at in (("travel", "ramp(-1 -> 1, 0s..10s)"), ("still", "0")):
        text = (f"corpus default\nfps 25\nduration 10s\nroot in place\n"
                f"dancer d at ({at}, 0, 0) {{\n  voice v {{ scale 8 follow take \"61_10\" 0s..19s loop }}\n}}\n")
        (m,) = engine.render(text).values()
        out = tmp_path / f"{name}.png"
        pv.preview(m, out, every=25)
        rgb = np.asarray(Image.open(out).convert("RGB")).astype(int)
        strip = rgb[int(rgb.shape[0] * 0.62):]  # the stage strip under the rows of poses
        blue = np.array([int(DANCER_COLORS[0][i:i + 2], 16) for i in (1, 3, 5)])
        cols = np.flatnonzero((np.abs(strip - blue).sum(axis=-1) < 60).any(axis=0))
        spans[name] = (cols.max() - cols.min()) / rgb.shape[1] if cols.size else 0.0
    assert spans["travel"] > 0.5 and spans["still"] < 0.1, spans


# --- ensembles --------------------------------------------------------------------------------
ENSEMBLE = """corpus default
fps 25
duration 4s
seed 3
scale 8
root in place

dancer lead at (0, 0, 0) {
  voice v { follow take "61_10" 0s..19s loop }
}

group chorus 15 {
  place grid 5 spacing 1.6 center (0, -3)
  around lead.v
  unison
  density 10/s
  voice v { resolve match k=4 }
}
"""


@pytest.fixture(scope="module")
def ensemble() -> Motion:
    """Sixteen dancers (a lead and a chorus of 15 in a 5 x 3 grid behind it), 4 s at 25 fps."""
    import engine
    from engine.rendering.output import combine_dancers

    m = combine_dancers(engine.render(ENSEMBLE))
    return Motion(m.skeleton, m.fps, m.root_positions, m.rotations, m.translations, name="ens")


def hex_rgb(c: str) -> np.ndarray:
    return np.array([int(c[i:i + 2], 16) for i in (1, 3, 5)])


def test_sixteen_dancers_get_sixteen_distinct_colours():
    colours = [figures.dancer_color(k) for k in range(16)]
    assert len(set(colours)) == 16
    rgb = np.array([hex_rgb(c) for c in colours])
    gaps = np.abs(rgb[:, None] - rgb[None]).sum(-1)[~np.eye(16, dtype=bool)]
    assert gaps.min() > 60  # far apart in RGB, not shades of one another
    assert colours[:6] == list(figures.DANCER_COLORS[:6])  # a duet's colours are the ones it always had


def test_the_ensemble_sheet_shows_every_dancer_as_a_disc_at_its_spot_on_the_stage(ensemble, tmp_path):
    """In the top view under the poses each of the 16 dancers is a disc of its own colour, at
    the place the render put its hips, and the discs are large enough to read."""
    out = tmp_path / "ens.png"
    pv.preview(ensemble, out, every=25)
    rgb = np.asarray(Image.open(out).convert("RGB")).astype(int)
    dancers = figures.find_dancers(ensemble.skeleton, ensemble.name)
    assert len(dancers) == 16
    pos = __import__("corpus.fk", fromlist=["fk_motion"]).fk_motion(ensemble)[0]
    hips = np.array([pos[d.joints[0]][[0, 2]] for d in dancers])  # (16, 2) x, z at the first moment
    found = []
    for k in range(16):
        near = np.abs(rgb - hex_rgb(figures.dancer_color(k))).sum(-1) < 12
        near[: rgb.shape[0] // 2] = False  # the top view is the lower part of the sheet
        ys, xs = np.nonzero(near)
        assert ys.size > 150, f"dancer {k} has no disc ({ys.size} px)"  # a disc of radius ~9 px
        found.append((np.median(xs), np.median(ys)))
    found = np.array(found)
    # Sheet x grows with world x, sheet y with world z (z drawn downwards): the discs keep the
    # order and proportions of the stage.
    for axis in (0, 1):
        r = np.corrcoef(found[:, axis], hips[:, axis])[0, 1]
        assert r > 0.97, (axis, r)
    gaps = np.linalg.norm(found[:, None] - found[None], axis=-1)[~np.eye(16, dtype=bool)]
    assert gaps.min() > 40  # pixels between the closest two: none overlaps another
    again = tmp_path / "again.png"
    pv.preview(ensemble, again, every=25)
    assert again.read_bytes() == out.read_bytes()


def test_the_legend_names_every_dancer_of_an_ensemble_on_more_lines(ensemble, tmp_path):
    """No "+ N more": the legend of 16 dancers wraps onto a second line of the sheet and of the
    video, and every dancer's colour is in the legend band."""
    fig, cv, _ = canvas.new_figure(1600, 200)
    labels = canvas.draw_legend(fig, cv, figures.find_dancers(ensemble.skeleton), 12, 190, 11.0, title="ens")
    texts = [t.get_text() for t in labels]
    assert not any("more" in t for t in texts)
    assert [t.split(" ", 1)[1] for t in texts[1:]] == ["lead"] + [f"chorus_{i}" for i in range(1, 16)]
    assert canvas.legend_lines(labels, 11.0) >= 2
    out = tmp_path / "ens.mp4"
    pv.preview(ensemble, out, end=0.4, progress=False)
    frame = decode(out)[0].astype(int)
    band = frame[: int(frame.shape[0] * 0.2)]
    for k in range(16):
        c = hex_rgb(figures.dancer_color(k))
        assert (np.abs(band - c).sum(-1) < 40).sum() > 20, f"dancer {k} missing from the legend"
    rows = np.nonzero(figure_mask(band).any(axis=1))[0]
    assert rows.max() - rows.min() > 25  # two lines of names, not one


def test_the_ensemble_video_frames_every_dancer_and_a_gif_keeps_their_colours(ensemble, tmp_path):
    mp4, gif = tmp_path / "ens.mp4", tmp_path / "ens.gif"
    pv.preview(ensemble, mp4, end=0.4, progress=False)
    pv.preview(ensemble, gif, end=0.2, progress=False)
    frame = decode(mp4)[0]
    assert not touches_border(figure_mask(frame))
    g = np.asarray(Image.open(gif).convert("RGB")).astype(int)
    stage = g[int(g.shape[0] * 0.2):]
    for k in range(16):
        c = hex_rgb(figures.dancer_color(k))
        assert (np.abs(stage - c).sum(-1) == 0).sum() > 10, f"dancer {k}'s colour is lost in the GIF"


def test_on_a_tiny_frame_the_legend_keeps_to_its_lines_and_counts_the_rest(ensemble, tmp_path):
    dancers = figures.find_dancers(ensemble.skeleton)
    fig, cv, _ = canvas.new_figure(200, 100)
    labels = canvas.draw_legend(fig, cv, dancers, 6, 95, 7.0, title="ens", max_lines=2)
    assert canvas.legend_lines(labels, 7.0) <= 2
    shown = [t.get_text() for t in labels[1:-1]]
    assert labels[-1].get_text() == f"+ {16 - len(shown)} more"
    out = tmp_path / "tiny.mp4"
    pv.preview(ensemble, out, end=0.2, width=200, progress=False)
    frame = decode(out)[0]
    assert figure_mask(frame[frame.shape[0] // 2:]).sum() > 200  # the dancers still have the frame

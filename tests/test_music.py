"""Dancing to music: the analysis of a real recording, music in scores, previews you can hear.

Real material: scores/music/no-frills-salsa.ogg ("No Frills Salsa", Kevin MacLeod, CC BY 4.0;
scores/music/CREDITS.md). Its analysis is cached by content in the user's cache, so only the
first test run pays for it (a few seconds on two cores).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import engine
from engine.music.analysis import ANALYSIS_VERSION, FEATURES
from engine.music.cache import analyze
from engine.score import ScoreError, format_score, parse

ROOT = Path(__file__).resolve().parents[1]
SALSA = ROOT / "scores" / "music" / "no-frills-salsa.ogg"
#: "Downtown Boogie" (Bryan Teoh, CC0), in the data folder beside the repository (as in CI).
BOOGIE = ROOT.parent / "shared" / "data" / "music" / "FreePD_-_Bryan_Teoh_-_Downtown_Boogie.mp3"


@pytest.fixture(scope="module")
def salsa():
    return analyze(SALSA)


def _score(tmp_path: Path, body: str, header: str = "") -> Path:
    text = (f'corpus default\nfps 50\nduration 12s\nseed 5\nmusic "{SALSA}" from 20s\n{header}\n'
            f'dancer solo at (0, 0, 0) {{\n  scale 8\n{body}\n}}\n')
    p = tmp_path / "s.gds"
    p.write_text(text)
    return p


# ---- the analysis ---------------------------------------------------------------------------
def test_the_salsa_has_its_tempo_beats_and_bounded_features(salsa):
    assert 140 <= salsa.tempo <= 148  # about 144 BPM by ear and by onset autocorrelation
    assert abs(salsa.duration - 167.2) < 0.2
    gaps = np.diff(salsa.beats)
    assert np.all(gaps > 0) and abs(np.median(gaps) - 60 / salsa.tempo) < 1e-9
    assert len(salsa.beats) > 350
    # downbeats are every fourth beat, from one phase
    first = int(np.searchsorted(salsa.beats, salsa.downbeats[0]))
    assert first < 4 and np.array_equal(salsa.downbeats, salsa.beats[first::4])
    for name in FEATURES:
        f = salsa.features[name]
        assert f.dtype == np.float32 and f.min() >= 0 and f.max() <= 1
        assert f.std() > 0.05, name  # it moves with the music
    # silence after the end
    assert salsa.feature("loudness", [salsa.duration + 1.0])[0] == 0.0


def test_a_second_analysis_reads_the_cache_without_an_audio_library(salsa, monkeypatch):
    from engine.music import cache

    monkeypatch.setattr(cache, "_MEMO", {})
    monkeypatch.setitem(sys.modules, "librosa", None)  # importing it would fail
    monkeypatch.setitem(sys.modules, "soundfile", None)
    again = analyze(SALSA)
    assert np.array_equal(again.beats, salsa.beats) and again.sha256 == salsa.sha256


def _f_measure(found: np.ndarray, reference: np.ndarray, window: float = 0.07) -> float:
    # Beat-tracking F-measure (mir_eval's): a found beat within `window` s of a reference beat,
    # each reference beat matched once.
    used = np.zeros(reference.shape[0], dtype=bool)
    hits = 0
    for t in found:  # one step per beat
        gaps = np.where(used, np.inf, np.abs(reference - t))
        j = int(np.argmin(gaps))
        if gaps[j] <= window:
            used[j] = True
            hits += 1
    return 2.0 * hits / (found.shape[0] + reference.shape[0])


@pytest.mark.slow
@pytest.mark.parametrize("path", [SALSA, BOOGIE], ids=["salsa", "boogie"])
def test_the_beats_and_tempo_agree_with_librosas_tracker(path):
    """The analysis's own numpy beat tracker against librosa.beat.beat_track on the same mel
    onset strength computed by librosa from the same signal: beats within 70 ms (F-measure),
    the tempo within 2 %, the onsets' count within 2 %."""
    if not path.is_file():
        pytest.skip(f"{path.name} is not beside the repository")
    librosa = pytest.importorskip("librosa")
    from engine.music.analysis import HOP, analyze_signal
    from engine.music.audio import read_audio

    y, sr = read_audio(path)
    ours = analyze_signal(y, sr)
    spec = np.abs(librosa.stft(y, n_fft=2048, hop_length=HOP))
    mel = librosa.feature.melspectrogram(S=spec ** 2, sr=sr, n_mels=128)
    onset = librosa.onset.onset_strength(S=librosa.power_to_db(mel), sr=sr, hop_length=HOP)
    _, frames = librosa.beat.beat_track(onset_envelope=onset, sr=sr, hop_length=HOP)
    beats = librosa.frames_to_time(frames, sr=sr, hop_length=HOP)
    onsets = librosa.onset.onset_detect(onset_envelope=onset, sr=sr, hop_length=HOP, units="time")
    assert _f_measure(ours.beats, beats) >= 0.95
    assert ours.tempo == pytest.approx(60.0 / np.median(np.diff(beats)), rel=0.02)
    assert abs(len(ours.onsets) - len(onsets)) <= 0.02 * len(onsets)


def test_a_first_analysis_imports_no_librosa_numba_or_scipy(tmp_path):
    """Importing librosa (numba compiling its kernels) takes longer than the whole analysis, so
    a first analysis in a fresh process reads with soundfile and computes with numpy alone."""
    code = ("import sys\nfrom engine.music.cache import analyze\n"
            f"a = analyze({str(SALSA)!r}, use_cache=False)\n"
            "print(len(a.beats), sorted(m for m in ('librosa', 'numba', 'scipy') if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "GDANCE_CACHE": str(tmp_path)})
    assert r.returncode == 0, r.stderr
    beats, modules = r.stdout.split(maxsplit=1)
    assert int(beats) > 350 and modules.strip() == "[]", r.stdout
    assert list((tmp_path / "music").glob(f"*-v{ANALYSIS_VERSION}.npz"))  # cached under this version


def test_the_beat_map_inverts_and_follows_local_tempo(salsa):
    b = np.array([-2.0, 0.0, 3.5, 10.0, len(salsa.beats) + 5.0])
    assert np.allclose(salsa.time_to_beat(salsa.beat_to_time(b)), b)
    t = salsa.beats[10] + 1e-3
    assert salsa.tempo_at([t])[0] == pytest.approx(60 / (salsa.beats[11] - salsa.beats[10]))


@pytest.mark.parametrize("case", ["garbage", "empty", "silent", "short", "missing"])
def test_bad_audio_is_one_clear_line(tmp_path, gdance_cmd, case):
    import soundfile as sf

    path = tmp_path / f"{case}.wav"
    if case == "garbage":
        path.write_bytes(b"RIFF\x00\x00not audio at all" * 40)
    elif case == "empty":
        path.write_bytes(b"")
    elif case == "silent":
        sf.write(path, np.zeros(44100 * 4, np.float32), 44100)
    elif case == "short":
        sf.write(path, 0.3 * np.sin(np.arange(22050) / 20.0).astype(np.float32), 44100)
    r = subprocess.run(gdance_cmd + ["music", "analyze", str(path), "--no-cache"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], r.stderr
    words = {"garbage": "cannot", "empty": "cannot", "silent": "silent", "short": "long", "missing": "not found"}
    assert words[case] in lines[0]


# ---- music in a score -----------------------------------------------------------------------
def test_music_statements_print_canonically():
    text = ('music "song.ogg" from 10s\ntempo music\n\ndancer a {\n  voice v {\n    on downbeats every 2\n'
            '    density music loudness -> 2/s..8/s curve exp\n    gain music beat\n    follow take "61_01"\n  }\n}\n')
    once = format_score(parse(text))
    assert once == text and format_score(parse(once)) == once


def test_check_names_a_missing_music_file_and_loads_no_torch(tmp_path):
    p = tmp_path / "m.gds"
    p.write_text('corpus default\nduration 5s\nmusic "nowhere.ogg"\n'
                 'dancer a { voice v { scale 8 follow take "61_01" } }\n')
    code = ("import sys\nfrom engine.score import check_file, ScoreError\n"
            f"try:\n    check_file({str(p)!r})\nexcept ScoreError as e:\n    print(e)\n"
            "print('torch' in sys.modules, 'faiss' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert re.search(rf"{re.escape(str(p))}:3:1: music 'nowhere.ogg': music file not found", r.stdout), r.stdout
    assert r.stdout.strip().endswith("False False")


def test_music_values_need_the_music_and_a_known_feature(tmp_path):
    p = tmp_path / "m.gds"
    p.write_text('corpus default\nduration 5s\ndancer a { voice v { scale 8 gain music loudness '
                 'follow take "61_01" } }\n')
    with pytest.raises(ScoreError, match=r"m.gds:3:35: music loudness needs the score.s music"):
        engine.load_score(p)
    q = _score(tmp_path, '  voice v { gain music loudnes follow take "61_01" }')
    with pytest.raises(ScoreError, match=r"s.gds:9:18: the music has no feature 'loudnes'") as e:
        engine.load_score(q)
    assert "did you mean loudness" in e.value.diagnostics[0].expected


def test_a_voice_on_beats_starts_its_grains_on_the_beats(tmp_path, salsa):
    p = _score(tmp_path, '  voice v { on beats follow take "61_03" 0s..20s loop resolve match k=2 }')
    result = engine.render_result(p)
    times = result.voices[0].times
    beats = salsa.beats - 20.0
    beats = beats[(beats >= 0) & (beats < 12.0)]
    assert len(times) == len(beats)
    assert np.max(np.abs(times - beats)) <= 1 / 50 + 1e-9  # within one output frame


def test_downbeats_every_two_and_beats_in_the_music_tempo(tmp_path, salsa):
    p = _score(tmp_path, '  voice v { on downbeats every 2 follow take "61_03" 0s..20s loop '
                         'gain ramp(0 -> 1, 0s..8 beats) resolve match k=2 }', header="tempo music")
    program = engine.load_score(p)
    voice = program.voice("solo.v")
    down = salsa.downbeats[::2] - 20.0
    assert np.allclose(voice.onsets, down[(down >= 0) & (down < 12)])
    # `8 beats` counts eight of the recording's beats from score time 0
    b0 = salsa.time_to_beat(20.0)
    eight = salsa.beat_to_time(b0 + 8) - 20.0
    ramp = voice.gain
    assert ramp.evaluate([eight])[0] == pytest.approx(1.0) and ramp.evaluate([eight * 0.5])[0] < 0.6


def test_a_rate_per_beat_follows_the_recordings_local_tempo(tmp_path, salsa):
    p = _score(tmp_path, '  voice v { density 2/beat follow take "61_03" 0s..20s loop }', header="tempo music")
    density = engine.load_score(p).voice("solo.v").density
    t = np.array([0.5, 3.0, 7.25])
    assert np.allclose(density.evaluate(t), 2 * salsa.tempo_at(t + 20.0) / 60.0)


def test_density_follows_loudness(tmp_path, salsa):
    p = _score(tmp_path, '  voice v { density music loudness -> 2/s..10/s follow take "61_03" 0s..20s loop }')
    sig = engine.load_score(p).voice("solo.v").density
    t = np.linspace(0, 11.9, 50)
    assert np.allclose(sig.evaluate(t), 2 + 8 * salsa.feature("loudness", t + 20.0))


# ---- previews you can hear ----------------------------------------------------------------
def _stream_seconds(path: Path, stream: str) -> float:
    import imageio_ffmpeg

    r = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "info", "-i", str(path), "-map", stream, "-c", "copy",
                        "-f", "null", "-"], capture_output=True, text=True, timeout=120)
    h, m, s = re.findall(r"time=(\d+):(\d+):([\d.]+)", r.stderr)[-1]
    return 3600 * int(h) + 60 * int(m) + float(s)


def test_a_preview_carries_the_scores_music_in_sync(tmp_path, gdance_cmd):
    p = _score(tmp_path, '  voice v { on beats follow take "61_03" 0s..20s loop resolve match k=2 }')
    bvh = tmp_path / "out.bvh"
    subprocess.run(gdance_cmd + ["render", str(p), "-o", str(bvh), "--duration", "4"], check=True,
                   capture_output=True, timeout=300)
    mp4 = tmp_path / "out.mp4"
    r = subprocess.run(gdance_cmd + ["preview", str(bvh), "-o", str(mp4), "--score", str(p), "--width", "320",
                                     "--no-progress"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "from 20 s" in r.stdout
    frames = 4 * 50
    audio = _stream_seconds(mp4, "0:a")
    assert abs(audio - frames / 50) <= 1 / 50 + 1e-6, audio
    assert _stream_seconds(mp4, "0:v") > 0


# ---- docs/music.md ---------------------------------------------------------------------------
_BLOCK = re.compile(r"^```gds([^\n]*)\n(.*?)^```", re.S | re.M)


def _doc_examples():
    text = (ROOT / "docs" / "music.md").read_text(encoding="utf-8")
    return [(m.group(1).strip() or "score", m.group(2)) for m in _BLOCK.finditer(text)]


@pytest.mark.parametrize("kind,body", _doc_examples())
def test_every_example_of_the_music_page_renders(kind, body):
    from engine.rendering.inputs import score_from_text

    if kind == "voice":
        body = ('corpus default\nfps 50\nduration 10s\nmusic "music/no-frills-salsa.ogg" from 20s\n'
                f'dancer solo at (0, 0, 0) {{\n  scale 8\n{body}\n}}\n')
    program = score_from_text(body, path=str(ROOT / "scores" / "doc-music.gds"))
    assert program.music is not None and program.music.sha256
    dancers = engine.render(program, duration=3)
    (m,) = dancers.values()
    assert m.num_frames == 150 and np.ptp(m.rotations, axis=0).max() > 0.05  # it moves


def test_the_salsa_duet_moves_with_the_musics_loudness():
    """scores/salsa.gds binds density and gain to the loudness: the dancers' motion energy (sum
    of joint speeds, both dancers) follows it over 1-second windows with Pearson r >= 0.5."""
    from corpus.fk import figure_height, fk_motion
    from engine.views.report import joint_speeds

    score = ROOT / "scores" / "salsa.gds"
    program = engine.load_score(score)
    dancers = engine.render(program)
    energy = 0
    for m in dancers.values():
        energy = energy + joint_speeds(fk_motion(m), m.fps, figure_height(m.skeleton)).sum(axis=1)
    fps = program.fps
    w = int(fps)
    k = energy.shape[0] // w
    e = energy[:k * w].reshape(k, w).mean(axis=1)
    t = (np.arange(k * w) + 0.5) / fps + program.music.start
    loud = analyze(program.music.path).feature("loudness", t).reshape(k, w).mean(axis=1)
    r = np.corrcoef(e, loud)[0, 1]
    assert r >= 0.5, r

"""``gdance render --midi-file`` with a MIDI file shorter or longer than the score: the score's
duration is rendered (or ``--duration``), controllers hold their last value past the file's
end, and one stderr line says what happened. Real MIDI files, written by
:func:`engine.rendering.controllers.write_midi_file`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from corpus.bvh import read_bvh
from engine.cli.main import main
from engine.rendering.controllers import ControllerTimeline, write_midi_file

SCORE = """\
corpus default
fps 50
duration 4s
seed 4

dancer solo at (0, 0, 0) {
  voice steps {
    scale 8
    follow take "61_03" 2s..8s
    resolve match k=2
    density midi cc 1 ch 1 -> 5/s..25/s default 10/s
    window hann(floor=0.05)
  }
}
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("midi")
    (d / "score.gds").write_text(SCORE)
    return d


def midi(folder: Path, name: str, seconds: float, events=((1.0, 1, 1, 120), (1.5, 1, 1, 0), (2.5, 1, 1, 127))) -> Path:
    """A MIDI file of ``seconds`` with controller 1 on channel 1 moving at 1, 1.5 and 2.5 s."""
    return write_midi_file(folder / name, ControllerTimeline(events, duration=seconds), 50.0)


def render(folder: Path, capsys, *extra: str) -> tuple[np.ndarray, list[str]]:
    out = folder / "out.bvh"
    assert main(["render", str(folder / "score.gds"), "-o", str(out), "--no-progress", *extra]) == 0
    m = read_bvh(out)
    frames = np.concatenate([m.root_positions, m.rotations.reshape(m.num_frames, -1)], axis=1)
    return frames, [line for line in capsys.readouterr().err.splitlines() if line.strip()]


def test_a_shorter_midi_file_renders_the_whole_score_holding_the_last_values(folder, capsys):
    short = midi(folder, "short.mid", 3.0)
    full = midi(folder, "full.mid", 4.0)
    frames, err = render(folder, capsys, "--midi-file", str(short))
    assert frames.shape[0] == 4 * 50  # the score's 4 s, not the file's 3 s
    assert err == [f"{short} is 3 s long, the score 4 s: rendering 4 s, every controller holding its last value "
                   "from 3 s"]
    # Holding: the same frames as a file that lasts the whole score with the same changes.
    same, err = render(folder, capsys, "--midi-file", str(full))
    assert err == [] and np.array_equal(frames, same)
    # and the controller did something: without it the motion differs after the first change
    plain, _ = render(folder, capsys)
    assert np.array_equal(frames[:50], plain[:50]) and np.abs(frames[60:] - plain[60:]).max() > 1e-2


def test_a_longer_midi_file_renders_the_score_unless_a_duration_is_given(folder, capsys):
    long = midi(folder, "long.mid", 6.0)
    frames, err = render(folder, capsys, "--midi-file", str(long))
    assert frames.shape[0] == 4 * 50
    assert err == [f"{long} is 6 s long, the score 4 s: rendering the score's 4 s (--duration 6 renders all of "
                   "the file)"]
    whole, err = render(folder, capsys, "--midi-file", str(long), "--duration", "6")
    assert whole.shape[0] == 6 * 50 and err == []
    assert np.array_equal(whole[:200], frames)  # causal: the first 4 s do not depend on what follows
    # a recorded take replayed at its own length: --duration shorter than the score, the file as long
    take = midi(folder, "take.mid", 2.0, events=((1.0, 1, 1, 120),))
    part, err = render(folder, capsys, "--midi-file", str(take), "--duration", "2")
    assert part.shape[0] == 2 * 50 and err == []
    # a file shorter than an explicit --duration says so too
    _, err = render(folder, capsys, "--midi-file", str(take), "--duration", "3")
    assert err == [f"{take} is 2 s long, --duration 3 s: rendering 3 s, every controller holding its last value "
                   "from 2 s"]

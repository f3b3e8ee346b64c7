"""Listening to a recording: beats, downbeats, tempo and smooth features of a music file, as a
score uses them (docs/music.md).

:func:`~.cache.analyze` reads a file (:mod:`.audio`), analyses it (:mod:`.analysis`, with
librosa's algorithms in numpy, :mod:`.dsp`) and keeps the result in the user's cache, keyed by
the file's content, so a second run reads numbers and imports no audio library. Knows nothing
of scores: the lowest layer of the engine.
"""

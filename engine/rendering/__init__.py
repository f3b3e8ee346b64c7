"""How a checked score becomes motion: onsets, latent targets, grains matched or decoded, mixed.

One module per stage (docs/render.md): :mod:`.scheduler` (onsets), :mod:`.latent` and
:mod:`.navigate` (latent targets), :mod:`.resolve` and :mod:`.decode` (grains), :mod:`.mix`
(windowed quaternion mixing), :mod:`.stream` (the block renderer carrying every stage's state),
:mod:`.offline` (the whole render), :mod:`.output` (files), :mod:`.controllers` (MIDI
controller values over time), :mod:`.inputs` (the program and corpus a render starts from).
Imports only :mod:`engine.score` and :mod:`corpus`.
"""

"""Playing a score in real time: the :class:`~.performance.Performance`, its render process,
the frame loop and clock, MIDI input ports and OSC output (docs/live.md).

Imports :mod:`engine.rendering`, :mod:`engine.score` and :mod:`corpus`; never :mod:`engine.views`.
"""

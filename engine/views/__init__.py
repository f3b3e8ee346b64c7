"""Pictures of motion and of the corpus: stick-figure previews and contact sheets, latent maps
and dimension sweeps, the quality report (docs/preview.md, docs/views.md).

Imports :mod:`engine.rendering`, :mod:`engine.score` and :mod:`corpus`; never :mod:`engine.live`.
"""

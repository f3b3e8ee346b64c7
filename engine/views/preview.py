"""Stick-figure previews of a motion: MP4 and GIF videos (:mod:`.video`), PNG contact sheets
(:mod:`.sheet`), chosen by the output file's extension."""

from __future__ import annotations

import os
from pathlib import Path

from corpus.errors import GdanceError
from corpus.motion import Motion
from engine.views.canvas import PreviewResult, output_format
from engine.views.sheet import render_contact_sheet
from engine.views.video import render_video

__all__ = ["preview", "render_video", "render_contact_sheet", "PreviewResult", "output_format"]


def preview(motion: Motion, path: str | os.PathLike, *, every: int | None = None, columns: int | None = None,
            progress: bool = True, **view) -> PreviewResult:
    """Render ``motion`` to ``path``: a video for ``.mp4``/``.gif``, a contact sheet for
    ``.png``. ``view`` holds the options both share (``fps`` is for videos only): see
    :func:`render_video` and :func:`render_contact_sheet`."""
    fmt = output_format(path)
    parent = Path(path).parent
    if str(parent) and not parent.is_dir():
        raise GdanceError("the output folder does not exist", str(parent))
    if fmt == "png":
        if view.pop("fps", None) is not None:
            raise GdanceError("--fps applies to videos, not to a .png contact sheet")
        return render_contact_sheet(motion, path, every=every, columns=columns, **view)
    if every is not None:
        raise GdanceError("--every applies to a .png contact sheet, not to a video")
    return render_video(motion, path, progress=progress, **view)

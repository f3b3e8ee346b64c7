"""Stick-figure videos: MP4 (through imageio-ffmpeg's ffmpeg) and GIF (Pillow).

Everything heavy is done once, vectorized, before the first frame is drawn: forward
kinematics of every frame, the orthographic projection of every point to the screen plane,
the bone segments and their floor shadows, and the camera path. The matplotlib figure is
built once; each frame only moves the line data and the axes limits, draws with Agg and hands
the RGBA buffer to ffmpeg (MP4) or Pillow (GIF).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from corpus.errors import GdanceError
from corpus.motion import Motion
from corpus.progress import progress_bar
from engine.views.canvas import (
    PreviewResult,
    TextStamp,
    canvas_rgba,
    check_angles,
    dancer_tracks,
    draw_legend,
    floor_grid,
    frame_range,
    ink_top,
    legend_line_height,
    measure_legend,
    new_figure,
    output_format,
    output_size,
    stroke_artists,
)
from engine.views.figures import (
    DEFAULT_AZIMUTH,
    DEFAULT_ELEVATION,
    DPI,
    GRID_COLOR,
    HEAD_RADIUS,
    TEXT_COLOR,
    dancer_color,
    frame_camera,
)

__all__ = ["gif_palette", "render_video"]


def _clock_text(t: float, frame: int, digits: int) -> str:
    return f"{t:7.2f} s   frame {frame:>{digits}d}"


def _gif_delay_cs(fps: float) -> int:
    """GIF frame delay in centiseconds for ``fps`` (at least 2: browsers slow shorter ones)."""
    return max(2, int(round(100.0 / fps)))


def render_video(
    motion: Motion,
    path: str | os.PathLike,
    *,
    fps: float | None = None,
    start: float | None = None,
    end: float | None = None,
    width: int | None = None,
    height: int | None = None,
    azimuth: float = DEFAULT_AZIMUTH,
    elevation: float | None = None,
    progress: bool = True,
    audio: str | os.PathLike | None = None,
    audio_start: float = 0.0,
) -> PreviewResult:
    """Render ``motion`` as an MP4 (H.264 through ffmpeg) or GIF (Pillow) video.

    Parameters
    ----------
    motion : the motion, one or several dancers (see :func:`find_dancers`).
    path : output file, ``.mp4`` or ``.gif``; written atomically.
    fps : output frame rate; default the motion's. GIF delays are whole centiseconds of at
        least 2, so a GIF plays at ``100 / round(100 / fps)`` fps, at most 50 (60 -> 50).
    start, end : seconds of the motion to render, both included; default all of it.
    width, height : pixels; default 960x540 (MP4) or 640x360 (GIF). Given one, the other
        keeps 16:9. MP4 sizes are rounded down to even numbers.
    azimuth, elevation : view direction in degrees (default 20 and 20).
    progress : show a tqdm progress bar on stderr.
    audio, audio_start : MP4 only: a music file muxed in (AAC), in sync: the motion's time 0 is
        ``audio_start`` seconds into the recording; the audio is cut or padded with silence to
        the video's length.
    """
    fmt = output_format(path)
    if fmt == "png":
        raise GdanceError("a .png output is a contact sheet: use render_contact_sheet", str(path))
    if audio is not None and fmt != "mp4":
        raise GdanceError("music can be muxed into an .mp4 preview only", str(path))
    if audio is not None and not Path(audio).is_file():
        raise GdanceError("music file not found", str(audio))
    w, h = output_size(fmt, width, height)
    elevation = DEFAULT_ELEVATION["video"] if elevation is None else float(elevation)
    check_angles(azimuth, elevation)
    i0, i1 = frame_range(motion, start, end)
    out_fps = motion.fps if fps is None else float(fps)
    if not (math.isfinite(out_fps) and out_fps > 0):
        raise GdanceError(f"--fps must be a positive number, got {out_fps:g}")
    if fmt == "gif":
        out_fps = 100.0 / _gif_delay_cs(out_fps)
    clip = motion.slice(i0, i1)
    if abs(out_fps - motion.fps) > 1e-9:
        from corpus.resample import resample

        clip = resample(clip, out_fps)
    n = clip.num_frames
    times = i0 / motion.fps + np.arange(n) / out_fps

    # Layout (pixels): a label band on top, the stage below it; the dancers stay inside the
    # stage less a margin that covers line width and head outline.
    px = h / 540.0
    band = int(round(max(22, 34 * px)))
    ml = mr = max(10.0, 20 * px)
    mb = mt = max(8.0, 14 * px)
    dancers, tracks, keep_xy, fig_h = dancer_tracks(clip, azimuth, elevation)
    font = max(7.0, 11.0 * px)
    src_frames = np.rint(times * motion.fps).astype(np.int64)
    digits = len(str(motion.num_frames - 1))
    clock = TextStamp("0123456789.-: sframe", font, TEXT_COLOR)
    clock_len = len(_clock_text(times[-1], src_frames[-1], digits))
    cx1 = int(round(w - mr * 0.6))
    cx0 = max(0, cx1 - clock.cell * clock_len)
    # The legend wraps before the clock; a large ensemble's extra lines make the band taller.
    legend_y = h - 0.22 * band
    legend_title = motion.name if len(dancers) > 1 and motion.name else ""
    legend_right = cx0 - 1.2 * font * DPI / 72
    # At most a third of the frame for names: a tiny frame keeps room for the dancers.
    max_lines = max(1, int((h / 3 - band) // legend_line_height(font)) + 1)
    lines = measure_legend(w, dancers, ml * 0.6, font, legend_title, legend_right, max_lines)
    band += int(math.ceil(max(0, lines - 1) * legend_line_height(font)))
    stage_h = h - band
    head_r = HEAD_RADIUS * fig_h
    safe_w, safe_h = w - ml - mr, stage_h - mb - mt
    center, half = frame_camera(keep_xy, safe_w / safe_h, out_fps, min_half_height=0.75 * fig_h)
    upp = 2 * half / safe_h  # world units per pixel, (F,)
    x0 = center[:, 0] - (safe_w / 2 + ml) * upp
    y0 = center[:, 1] - (safe_h / 2 + mb) * upp
    xlim = np.stack([x0, x0 + w * upp], axis=1)
    ylim = np.stack([y0, y0 + stage_h * upp], axis=1)

    fig, canvas, ax = new_figure(w, h)
    ax.set_position((0, 0, 1, stage_h / h))
    lw = max(1.4, 2.6 * px)
    grid = floor_grid(xlim, ylim, azimuth, elevation, fig_h)
    ax.plot(grid[:, 0], grid[:, 1], color=GRID_COLOR, lw=max(0.6, 0.9 * px), zorder=1)
    artists = stroke_artists(ax, tracks, 0, lw)
    # The static labels are drawn once; their pixels are pasted into every frame, because
    # drawing text is the slowest thing Agg does here.
    labels = draw_legend(fig, canvas, dancers, ml * 0.6, legend_y, font, title=legend_title, right_px=legend_right,
                         max_lines=max_lines)
    ax.set_xlim(xlim[0])
    ax.set_ylim(ylim[0])
    canvas.draw()
    label_px = min(int(math.ceil(max(t.get_window_extent().x1 for t in labels))) + 2 if labels else 0, w)
    label_band = canvas_rgba(canvas, w, h)[:band].copy()
    for t in labels:
        t.remove()
    label_px = max(0, min(label_px, cx0 - 4))  # on a narrow frame the clock wins over the legend
    # Line the clock's ink up with the legend's.
    shift = (ink_top(label_band) if labels else int(h - legend_y)) - clock.ink_top
    cy0, skip = max(0, shift), max(0, -shift)  # frame rows from cy0 take stamp rows from skip
    cy1 = min(band, cy0 + clock.height - skip)

    def draw(f: int) -> np.ndarray:
        units_px = stage_h / (ylim[f, 1] - ylim[f, 0])
        for t, (sh, bo, fi, he) in zip(tracks, artists):
            sh.set_data(t.shadow[f, :, 0], t.shadow[f, :, 1])
            bo.set_data(t.bones[f, :, 0], t.bones[f, :, 1])
            fi.set_data(t.fine[f, :, 0], t.fine[f, :, 1])
            if he is not None:
                he.set_data(t.head[f, :, 0], t.head[f, :, 1])
                he.set_markersize(2 * head_r * units_px * 72 / DPI)
        ax.set_xlim(xlim[f])
        ax.set_ylim(ylim[f])
        canvas.draw()
        buf = canvas_rgba(canvas, w, h)
        buf[:band, :label_px] = label_band[:, :label_px]
        stamp = clock.render(_clock_text(times[f], src_frames[f], digits).rjust(clock_len))
        buf[cy0:cy1, cx0:cx1] = stamp[skip: skip + cy1 - cy0, stamp.shape[1] - (cx1 - cx0):]
        return buf

    bar = progress_bar(total=n, unit="frame", desc=f"preview {Path(path).name}", enabled=progress)
    try:
        if fmt == "mp4":
            _write_mp4(path, draw, n, w, h, out_fps, bar, audio, audio_start + i0 / motion.fps)
        else:
            _write_gif(path, draw, n, _gif_delay_cs(out_fps), bar, [dancer_color(k) for k in range(len(dancers))])
    finally:
        bar.close()
    return PreviewResult(Path(path), fmt, w, h, n, out_fps)


def _write_mp4(path, draw, n: int, w: int, h: int, fps: float, bar, audio=None, audio_start: float = 0.0) -> None:
    """H.264 (yuv420p, CRF 20) through imageio-ffmpeg's ffmpeg, written beside ``path`` and moved
    into place; each frame's RGBA buffer is handed over without a copy. With ``audio``, the
    video is muxed with the recording from ``audio_start`` seconds (:func:`_mux_audio`)."""
    from corpus.atomic import atomic_path

    try:
        import imageio_ffmpeg
    except ImportError:
        raise GdanceError("MP4 output needs imageio-ffmpeg: pip install 'gdance[preview]'") from None
    with atomic_path(path, suffix=".mp4") as final:
        tmp = final if audio is None else Path(str(final) + ".video")
        # The temporary name ends in ".tmp", so the container is named explicitly (-f mp4).
        # Sizes are even already (output_size): macro_block_size 2 never rescales.
        writer = imageio_ffmpeg.write_frames(
            str(tmp), (w, h), pix_fmt_in="rgba", pix_fmt_out="yuv420p", fps=float(fps), quality=None,
            codec="libx264", macro_block_size=2, ffmpeg_log_level="error",
            output_params=["-preset", "veryfast", "-crf", "20", "-movflags", "+faststart", "-f", "mp4"])
        def send(data) -> None:
            try:
                writer.send(data)
            except (OSError, RuntimeError) as e:  # no binary for this platform, or ffmpeg failed
                writer.close()
                first = str(e).strip().splitlines()
                raise GdanceError(f"ffmpeg failed: {first[0] if first else type(e).__name__}", str(path)) from None

        try:
            send(None)  # starts ffmpeg
            for f in range(n):
                send(draw(f).data)
                bar.update()
        finally:
            writer.close()  # waits for ffmpeg to finish the file (or stops it)
        if audio is not None:
            try:
                _mux_audio(tmp, audio, audio_start, final, n / fps, path)
            finally:
                tmp.unlink(missing_ok=True)


def _mux_audio(video, audio, start: float, out, seconds: float, path) -> None:
    """``video`` (H.264, copied) plus ``audio`` from ``start`` s as AAC, cut or padded with
    silence to ``seconds`` (the video's length), into ``out``."""
    import subprocess

    import imageio_ffmpeg

    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-v", "error", "-i", str(video), "-ss", f"{max(start, 0.0):.6f}",
           "-i", str(audio), "-map", "0:v:0", "-map", "1:a:0", "-c:v", "copy", "-c:a", "aac", "-b:a", "160k",
           "-af", "apad", "-t", f"{seconds:.6f}", "-movflags", "+faststart", "-f", "mp4", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ["no message"])[-1]
        raise GdanceError(f"muxing the music failed (ffmpeg: {last[:200]})", str(path))


def gif_palette(colors: list[str]) -> np.ndarray:
    """``(P, 3)`` uint8 GIF palette: each of ``colors`` (``#rrggbb``) in 8 steps from itself to
    white (the anti-aliased edges of its lines), the greys of text, grid and shadow from black
    to white, and white. Every dancer keeps its exact colour, so no two dancers of an ensemble
    merge into one palette entry (a palette fitted to the pixels would merge the rare ones)."""
    rgb = np.array([[int(c[i: i + 2], 16) for i in (1, 3, 5)] for c in colors], dtype=np.float64).reshape(-1, 3)
    t = np.linspace(0.0, 1.0, 8, endpoint=False)[:, None, None]  # 0 = the colour itself
    ramps = (rgb[None] * (1 - t) + 255.0 * t).reshape(-1, 3)
    greys = np.repeat(np.linspace(0.0, 255.0, 32)[:, None], 3, axis=1)
    pal = np.unique(np.rint(np.concatenate([ramps, greys])).astype(np.uint8), axis=0)
    if len(pal) > 256:  # more than about 28 dancers: fewer steps per colour
        pal = np.unique(np.rint(np.concatenate([rgb * 0.5 + 127.5, rgb, greys])).astype(np.uint8), axis=0)[:256]
    return pal


def _write_gif(path, draw, n: int, delay_cs: int, bar, colors: list[str] | None = None) -> None:
    from PIL import Image

    from corpus.atomic import atomic_path

    # One fixed palette for the whole clip, so colours do not flicker between frames.
    pal = gif_palette(list(colors or []))
    palette = Image.new("P", (1, 1))
    palette.putpalette(pal.ravel().tolist() + pal[-1].tolist() * (256 - len(pal)))
    frames = []
    for f in range(n):
        frames.append(Image.fromarray(draw(f)[..., :3]).quantize(palette=palette, dither=Image.Dither.NONE))
        bar.update()
    with atomic_path(path, suffix=".gif") as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=delay_cs * 10,
                       loop=0, optimize=False)

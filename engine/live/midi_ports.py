"""MIDI input ports: listing, choosing and opening them, messages queued for the live loop.

:func:`open_input` chooses the backend the mido way (``MIDO_BACKEND``, e.g.
``mido.backends.rtmidi/UNIX_JACK``). With an rtmidi backend it listens through python-rtmidi
directly so that malformed byte sequences reach :func:`~engine.rendering.controllers.classify_message` and are counted (mido's
rtmidi callback drops them silently); with any other backend it uses mido's own port. Incoming
messages land in a thread-safe queue that the live loop drains once per frame
(:meth:`MidiInput.drain`); the loop keeps the last value per controller of what it drained
(a burst of messages costs one change per controller per frame). Sysex, MIDI clock and active
sensing are not filtered out by the port: they arrive and are counted as ``other``.
"""

from __future__ import annotations

import queue
from collections.abc import Callable
from typing import Any

from corpus.errors import GdanceError

__all__ = ["MidiInput", "open_input", "open_rtmidi", "choose_port", "list_ports", "backend_name", "DEFAULT_CLIENT_NAME"]

#: JACK/ALSA client name of gdance's ports. Never "gdance": a JACK client named like the server
#: (``jackd -n gdance``) removes the server's socket when it closes.
DEFAULT_CLIENT_NAME = "gdance-live"


def backend_name() -> str:
    """The mido backend in use, as ``MIDO_BACKEND`` spells it (module, ``/API`` if one is set)."""
    import mido

    b = mido.Backend()  # reads MIDO_BACKEND, as mido itself does
    return b.name + (f"/{b.api}" if b.api else "")


def _backend_error(e: BaseException, what: str) -> GdanceError:
    return GdanceError(
        f"cannot {what} with MIDI backend {backend_name()} ({str(e).strip() or type(e).__name__}); "
        "without ALSA (no /dev/snd) start a JACK server and set "
        "MIDO_BACKEND=mido.backends.rtmidi/UNIX_JACK (see docs/live.md)")


def list_ports() -> tuple[list[str], list[str]]:
    """``(input port names, output port names)`` of the mido backend (:class:`GdanceError` if it
    cannot be opened)."""
    import mido

    try:
        b = mido.Backend()
        return list(b.get_input_names()), list(b.get_output_names())
    except ImportError as e:
        raise GdanceError(f"MIDO_BACKEND names a backend that cannot be loaded ({e})") from None
    except Exception as e:  # rtmidi raises its own SystemError (an OSError) without a sequencer
        raise _backend_error(e, "list ports") from None


def choose_port(names: list[str], wanted: str) -> str:
    """The first of ``names`` that contains ``wanted`` (case-sensitive, then case-insensitive).

    Raises :class:`GdanceError` whose detail lists every available port.
    """
    for n in names:
        if wanted in n:
            return n
    for n in names:
        if wanted.lower() in n.lower():
            return n
    listing = "\n".join(f"  {n}" for n in names) if names else "  (none)"
    hint = "" if names else "\nstart the controller's software, or pass --virtual to open a port named NAME"
    raise GdanceError(f"no MIDI input port matches {wanted!r}", detail=f"available input ports:\n{listing}{hint}")


class MidiInput:
    """Incoming MIDI in a thread-safe queue: the port's thread pushes, the live loop drains.

    ``name`` is the port's full name (as other programs see it for a virtual port). Items are
    ``mido.Message`` objects or raw byte tuples (see :func:`~engine.rendering.controllers.classify_message`). Also usable
    without a port (``MidiInput("test")``) with :meth:`push` feeding it.
    """

    def __init__(self, name: str, closer: Callable[[], None] | None = None):
        self.name = name
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._closer = closer

    def push(self, item: Any) -> None:
        """Queue one message (any thread)."""
        self._queue.put(item)

    def drain(self, time: float | None = None) -> list[Any]:
        """Every message queued so far, oldest first (``time`` is ignored: a port delivers now)."""
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        if self._closer is not None:
            closer, self._closer = self._closer, None
            closer()

    def __enter__(self) -> "MidiInput":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_input(name: str, virtual: bool = False, client_name: str = DEFAULT_CLIENT_NAME) -> MidiInput:
    """Open the MIDI input to listen to.

    ``virtual=False``: connect to the first input port whose name contains ``name``
    (:func:`choose_port`; :class:`GdanceError` listing the ports if none does).
    ``virtual=True``: open a new port called ``name`` for controllers to connect to (it shows as
    ``<client_name>:<name>`` under JACK). The backend is mido's (``MIDO_BACKEND``).
    """
    import mido

    try:
        backend = mido.Backend()
        backend.module  # noqa: B018 -- loads it: a bad MIDO_BACKEND fails here
    except ImportError as e:
        raise GdanceError(f"MIDO_BACKEND names a backend that cannot be loaded ({e})") from None
    if backend.name == "mido.backends.rtmidi":
        return open_rtmidi(backend.api, name, virtual, client_name)
    try:
        if virtual:
            port = backend.open_input(name, virtual=True)
            inp = MidiInput(name, port.close)
        else:
            chosen = choose_port(list(backend.get_input_names()), name)
            port = backend.open_input(chosen)
            inp = MidiInput(chosen, port.close)
    except GdanceError:
        raise
    except Exception as e:
        raise _backend_error(e, "open a MIDI input") from None
    port.callback = inp.push
    return inp


def open_rtmidi(api: str | None, name: str, virtual: bool, client_name: str) -> MidiInput:
    """A :class:`MidiInput` listening through python-rtmidi directly (API ``api``, or the
    default), so malformed bytes, sysex, clock and active sensing all reach the queue."""
    import rtmidi

    rtapi = rtmidi.API_UNSPECIFIED
    if api:
        rtapi = getattr(rtmidi, "API_" + api.upper(), None)
        if rtapi is None:
            raise GdanceError(f"unknown rtmidi API {api!r} in MIDO_BACKEND (try UNIX_JACK or LINUX_ALSA)")
    try:
        rt = rtmidi.MidiIn(rtapi, name=client_name)
    except Exception as e:  # rtmidi.SystemError without a sequencer / server
        raise _backend_error(e, "open a MIDI input") from None
    try:
        if virtual:
            rt.open_virtual_port(name)
            full = name
        else:
            ports = rt.get_ports()
            full = choose_port(ports, name)
            rt.open_port(ports.index(full))
    except GdanceError:
        rt.delete()
        raise
    except Exception as e:
        rt.delete()
        raise _backend_error(e, f"open MIDI input {name!r}") from None
    inp = MidiInput(full)

    def close() -> None:
        rt.cancel_callback()
        rt.close_port()
        rt.delete()

    inp._closer = close
    # rtmidi drops sysex, MIDI clock and active sensing by default; take them, so that they are
    # counted as "other" like every message that is not a control change (docs/live.md).
    rt.ignore_types(sysex=False, timing=False, active_sense=False)
    # python-rtmidi calls back from its own thread with (bytes list, delta seconds).
    rt.set_callback(lambda event, _data: inp.push(tuple(event[0])))
    return inp

# .ci/jack.sh -- source this file (bash): a JACK server with the dummy driver for the MIDI tests.
#
# This machine (and CI) has no /dev/snd, so ALSA MIDI cannot open ports; a JACK server with the
# dummy audio driver gives python-rtmidi's UNIX_JACK API real MIDI ports; see CONTRIBUTING.md.
#   * installs jackd2 if `jackd` is missing (non-interactive: it asks about realtime priority otherwise)
#   * starts `jackd -n gdance -d dummy -r 48000 -p 1024` in the background unless it already runs
#   * waits (up to 20 s) until the server answers
#   * exports JACK_DEFAULT_SERVER=gdance and MIDO_BACKEND=mido.backends.rtmidi/UNIX_JACK, so every
#     later mido call (tests, `gdance live`) uses that server.
# Safe under `set -euo pipefail`; sourcing it twice reuses the running server.

if ! command -v jackd >/dev/null 2>&1; then
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q jackd2 \
    || { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q jackd2; }
fi
export JACK_DEFAULT_SERVER=gdance
export MIDO_BACKEND=mido.backends.rtmidi/UNIX_JACK
# Clients must never try to start a server of their own (the default one would need ALSA).
export JACK_NO_START_SERVER=1
export JACK_NO_AUDIO_RESERVATION=1
if ! jack_wait -s gdance -c 2>/dev/null | grep -q "^running"; then
  jackd -n gdance -d dummy -r 48000 -p 1024 >"${TMPDIR:-/tmp}/jackd-gdance.log" 2>&1 &
  if ! jack_wait -s gdance -w -t 20 >/dev/null 2>&1; then
    echo ".ci/jack.sh: jackd did not come up; its log:" >&2
    cat "${TMPDIR:-/tmp}/jackd-gdance.log" >&2 || true
    return 1 2>/dev/null || exit 1
  fi
fi

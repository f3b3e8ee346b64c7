"""`gdance lsp` spoken to over stdio, as an editor does: initialize, didOpen, didChange, completion, hover."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading

import pytest

from score_support import ROOT

pytest.importorskip("pygls")


class _Client:
    """A minimal LSP client: Content-Length framed JSON-RPC on the server's stdin/stdout."""

    def __init__(self):
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen([sys.executable, "-m", "engine", "lsp"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=str(ROOT), env=env)
        self.messages: queue.Queue = queue.Queue()
        self.next_id = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        out = self.proc.stdout
        while True:
            headers = {}
            while True:
                line = out.readline()
                if not line:
                    return
                line = line.strip()
                if not line:
                    break
                k, v = line.decode().split(":", 1)
                headers[k.lower()] = v.strip()
            self.messages.put(json.loads(out.read(int(headers["content-length"]))))

    def send(self, method, params, request=False):
        msg = {"jsonrpc": "2.0", "method": method, "params": params}
        if request:
            self.next_id += 1
            msg["id"] = self.next_id
        body = json.dumps(msg).encode()
        self.proc.stdin.write(b"Content-Length: %d\r\n\r\n" % len(body) + body)
        self.proc.stdin.flush()
        return msg.get("id")

    def wait(self, pred, timeout=120):
        while True:
            msg = self.messages.get(timeout=timeout)
            if pred(msg):
                return msg

    def request(self, method, params):
        rid = self.send(method, params, request=True)
        return self.wait(lambda m: m.get("id") == rid)

    def diagnostics(self, uri):
        return self.wait(lambda m: m.get("method") == "textDocument/publishDiagnostics"
                         and m["params"]["uri"] == uri)["params"]["diagnostics"]


@pytest.fixture()
def client():
    c = _Client()
    yield c
    try:
        c.request("shutdown", None)
        c.send("exit", None)
        c.proc.wait(timeout=20)
    finally:
        if c.proc.poll() is None:
            c.proc.kill()


def test_the_language_server_speaks_the_protocol(client, tmp_path):
    init = client.request("initialize", {"processId": None, "rootUri": None, "capabilities": {}})
    caps = init["result"]["capabilities"]
    assert caps["completionProvider"] and caps["hoverProvider"] and caps["textDocumentSync"]
    client.send("initialized", {})
    path = tmp_path / "six.gds"
    uri = path.as_uri()
    text = (ROOT / "tests" / "data" / "six_mistakes.gds").read_text()
    client.send("textDocument/didOpen", {"textDocument": {"uri": uri, "languageId": "gds", "version": 1,
                                                          "text": text}})
    found = client.diagnostics(uri)
    starts = [(d["range"]["start"]["line"] + 1, d["range"]["start"]["character"] + 1) for d in found]
    assert starts == [(10, 5), (11, 25), (15, 23), (16, 16), (20, 1), (21, 25)]
    assert found[0]["range"]["end"] == {"line": 9, "character": 10} and found[0]["severity"] == 1
    assert found[0]["message"].startswith("unexpected name 'densty' (did you mean 'density'?)")
    # the composer fixes the file, but for a take the corpus does not have: a meaning error, ranged
    fixed = ('fps 50\nduration 20s\nscale 8\ndancer d {\n  voice v {\n    follow take "61_99" 0s..10s\n'
             '    density 8/s\n  }\n}\n')
    client.send("textDocument/didChange", {"textDocument": {"uri": uri, "version": 2},
                                           "contentChanges": [{"text": fixed}]})
    found = client.diagnostics(uri)
    assert len(found) == 1 and found[0]["message"].startswith('unknown take "61_99"')
    assert found[0]["range"] == {"start": {"line": 5, "character": 4}, "end": {"line": 5, "character": 31}}
    client.send("textDocument/didChange", {"textDocument": {"uri": uri, "version": 3},
                                           "contentChanges": [{"text": fixed.replace("61_99", "61_01")}]})
    found = client.diagnostics(uri)  # clean now, but for the checker's warning (a thin density)
    assert [d["severity"] for d in found] == [2] and "thinly" in found[0]["message"]
    items = client.request("textDocument/completion", {"textDocument": {"uri": uri},
                                                       "position": {"line": 6, "character": 4}})["result"]
    labels = {i["label"] for i in (items["items"] if isinstance(items, dict) else items)}
    assert {"density", "voice", "lfo", "61_01", "61_15", "extent", "speed_mean"} <= labels
    hover = client.request("textDocument/hover", {"textDocument": {"uri": uri},
                                                  "position": {"line": 6, "character": 6}})["result"]
    assert "density" in hover["contents"]["value"]

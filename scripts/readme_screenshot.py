"""Regenerate docs/img/rerun_view.png: the rerun web viewer showing a demo-like recording.

Pipeline: a real demo recording (``sma-supervisor demo``: given with --mcap, or a --short demo
run first) -> ``sma-logs view --save`` -> ``rerun --serve-web`` on loopback -> headless Chromium (SwiftShader) driven over the DevTools protocol
(a minimal stdlib websocket client, no extra dependency) -> PNG, quantised to stay small.

    .venv/bin/python scripts/readme_screenshot.py [--mcap out/demo/X/demo.mcap] [--out PNG]

Also used by tests/test_logs_view.py (the headless-browser test).
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from contract.net import free_port

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


class _WebSocket:
    """Just enough of RFC 6455 for the DevTools protocol (text frames, client masking)."""

    def __init__(self, url: str, timeout_s: float = 120.0) -> None:
        assert url.startswith("ws://")
        hostport, _, path = url[5:].partition("/")
        host, _, port = hostport.partition(":")
        self.sock = socket.create_connection((host, int(port)), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        req = (
            f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n"
        )
        self.sock.sendall(req.encode())
        resp = b""
        while b"\r\n\r\n" not in resp:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("websocket handshake failed")
            resp += chunk
        if b" 101 " not in resp.split(b"\r\n", 1)[0]:
            raise ConnectionError(f"websocket handshake refused: {resp[:100]!r}")
        self.buf = resp.split(b"\r\n\r\n", 1)[1]
        self.next_id = 0

    def _recv_exact(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(1 << 16)
            if not chunk:
                raise ConnectionError("websocket closed")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def send(self, text: str) -> None:
        data = text.encode()
        head = bytearray([0x81])
        n = len(data)
        if n < 126:
            head.append(0x80 | n)
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        head += mask
        self.sock.sendall(bytes(head) + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def recv(self) -> str:
        parts = []
        while True:
            b0, b1 = self._recv_exact(2)
            n = b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack(">H", self._recv_exact(2))
            elif n == 127:
                (n,) = struct.unpack(">Q", self._recv_exact(8))
            payload = self._recv_exact(n)
            if b0 & 0x0F in (0x1, 0x0):
                parts.append(payload)
                if b0 & 0x80:
                    return b"".join(parts).decode()

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        mid = self.next_id
        self.send(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            msg = json.loads(self.recv())
            if msg.get("id") == mid:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def close(self) -> None:
        self.sock.close()


def image_stats(png: bytes) -> dict:
    """How far from blank a screenshot is: distinct colours, brightness spread, pixels in the
    sets' own colours (logs.palette) and how many of those colours show, map pixels."""
    import numpy as np
    from PIL import Image

    sys.path.insert(0, str(REPO))
    from logs.palette import SET_COLORS
    from logs.rerun_convert import WRINKLE_COLORS, _lut

    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    flat = a.reshape(-1, 3)
    distinct = len(np.unique(flat[:: max(1, flat.shape[0] // 200_000)], axis=0))
    sample = flat[:: max(1, flat.shape[0] // 400_000)].astype(int)
    pal = np.array(SET_COLORS)
    d = np.abs(sample[:, None, :] - pal[None, :, :]).max(axis=2)
    near = d.min(axis=1) <= 20
    which = d.argmin(axis=1)[near]
    per = np.bincount(which, minlength=len(pal))
    scale = flat.shape[0] / sample.shape[0]
    table, _ = _lut("viridis")
    maps = np.vstack([table[::4].astype(int), [WRINKLE_COLORS[("edge", "taut")]]])
    dm = np.abs(sample[:, None, :] - maps[None, :, :]).max(axis=2).min(axis=1)
    return {
        "distinct_colours": int(distinct),
        "std": float(a.std()),
        "series_pixels": int(near.sum() * scale),
        "set_colours_seen": int((per * scale >= 40).sum()),
        "map_pixels": int((dm <= 6).sum() * scale),
        "width": int(a.shape[1]),
        "height": int(a.shape[0]),
    }


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(timeout=5)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=5)


def screenshot(
    rrd: Path,
    out_png: Path,
    *,
    chrome: str | None = None,
    size: tuple[int, int] = (1280, 800),
    wait_s: float = 20.0,
    min_series_pixels: int = 2000,
    settle_s: float = 2.0,
    min_map_pixels: int = 0,
) -> dict:
    """Serve ``rrd`` with the rerun web viewer, screenshot it headless, write ``out_png``."""
    chrome = chrome or shutil.which("chromium") or shutil.which("chromium-browser")
    if chrome is None:
        raise FileNotFoundError("no chromium found (Debian: apt-get install chromium)")
    grpc_port, web_port, dbg_port = free_port(), free_port(), free_port()
    procs = []
    with tempfile.TemporaryDirectory() as profile:
        try:
            procs.append(
                subprocess.Popen(
                    [
                        str(BIN / "rerun"),
                        "--serve-web",
                        "--bind",
                        "127.0.0.1",
                        "--port",
                        str(grpc_port),
                        "--web-viewer-port",
                        str(web_port),
                        str(rrd),
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
            url = (
                f"http://127.0.0.1:{web_port}?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A"
                f"{grpc_port}%2Fproxy"
            )
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                try:
                    urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=1).read()
                    break
                except OSError:
                    time.sleep(0.2)
            procs.append(
                subprocess.Popen(
                    [
                        chrome,
                        "--headless=new",
                        "--no-sandbox",
                        "--disable-gpu",
                        "--enable-unsafe-swiftshader",
                        "--use-gl=angle",
                        "--use-angle=swiftshader",
                        "--disable-background-networking",
                        "--disable-component-update",
                        "--disable-sync",
                        "--no-first-run",
                        "--no-default-browser-check",
                        f"--user-data-dir={profile}",
                        f"--window-size={size[0]},{size[1]}",
                        f"--remote-debugging-port={dbg_port}",
                        "--remote-allow-origins=*",
                        url,
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
            ws_url = None
            deadline = time.monotonic() + 30
            while ws_url is None and time.monotonic() < deadline:
                try:
                    pages = json.loads(
                        urllib.request.urlopen(
                            f"http://127.0.0.1:{dbg_port}/json/list", timeout=1
                        ).read()
                    )
                    ws_url = next(
                        (p["webSocketDebuggerUrl"] for p in pages if p.get("type") == "page"), None
                    )
                except OSError:
                    pass
                if ws_url is None:
                    time.sleep(0.2)
            if ws_url is None:
                raise RuntimeError("chromium's DevTools endpoint did not come up")
            ws = _WebSocket(ws_url)
            try:
                png, stats = b"", {}
                t_end = time.monotonic() + wait_s
                while True:
                    time.sleep(2.0)
                    png = base64.b64decode(ws.call("Page.captureScreenshot", format="png")["data"])
                    stats = image_stats(png)
                    ready = (
                        stats["series_pixels"] >= min_series_pixels
                        and stats["map_pixels"] >= min_map_pixels
                    )
                    if ready or time.monotonic() > t_end:  # maps come last in the stream
                        break
                time.sleep(settle_s)  # let the rest of the data arrive, then the final shot
                png = base64.b64decode(ws.call("Page.captureScreenshot", format="png")["data"])
                stats = image_stats(png)
            finally:
                ws.close()
        finally:
            for p in reversed(procs):
                _stop(p)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    out_png.write_bytes(png)
    return stats


def _small_png(src: Path, dst: Path, colours: int = 192) -> None:
    from PIL import Image

    Image.open(src).convert("RGB").quantize(colors=colours).save(dst, optimize=True)


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs/img/rerun_view.png")
    ap.add_argument(
        "--mcap",
        type=Path,
        default=None,
        help="A demo recording (out/demo/<time>/demo.mcap); default: run `sma-supervisor "
        "demo --short` first and use its recording.",
    )
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        mcap = args.mcap
        if mcap is None:
            subprocess.run(
                [str(BIN / "sma-supervisor"), "demo", "--short", "--no-live", "--out", d],
                check=False,
                cwd=REPO,
            )
            mcap = Path(d) / "demo.mcap"
            if not mcap.exists():
                print("the demo wrote no recording", file=sys.stderr)
                return 1
        rrd = Path(d) / "view.rrd"
        subprocess.run([str(BIN / "sma-logs"), "view", str(mcap), "--save", str(rrd)], check=True)
        raw = Path(d) / "raw.png"
        stats = screenshot(
            rrd, raw, size=(1400, 850), wait_s=300.0, settle_s=20.0, min_map_pixels=3000
        )
        if stats["series_pixels"] < 2000:
            print(f"warning: the plots had not appeared yet ({stats}); try again", file=sys.stderr)
            return 1
        args.out.parent.mkdir(parents=True, exist_ok=True)
        _small_png(raw, args.out)
    print(f"wrote {args.out} from {mcap} ({args.out.stat().st_size // 1024} KiB, {stats})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

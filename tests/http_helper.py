#!/usr/bin/env python3
"""Helpers for the facetd HTTP tests (tests/t_http*.sh).

  fps PORT SECONDS [QUERY]      reads the live MJPEG stream; prints JSON
                                {frames, fps, width, height, states}
  snapshot-equal PNG FRAME      the snapshot's 16-bit pixels equal the PGM/PNG frame
  sse PORT SECONDS              reads the event stream; prints the event names, one a line
  load PORT SOCK CLIENTS SECONDS   CLIENTS concurrent HTTP clients (keep-alive
                                status requests), one live stream held open and
                                measurements back to back (over SOCK); prints JSON
  probe SOCK SECONDS            status over the socket every 10 ms; latency percentiles
"""
import json
import os
import socket
import struct
import sys
import threading
import time
import zlib

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from daemon_helper import request  # noqa: E402


def http_get_stream(port, path):
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    s.sendall(("GET %s HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n" % path).encode())
    return s


def dechunk_reader(s):
    """Yields body bytes of a chunked response (headers skipped)."""
    buf = b""
    while b"\r\n\r\n" not in buf:
        d = s.recv(65536)
        if not d:
            return
        buf += d
    head, buf = buf.split(b"\r\n\r\n", 1)
    chunked = b"chunked" in head.lower()
    while True:
        if not chunked:
            if buf:
                yield buf
            buf = s.recv(65536)
            if not buf:
                return
            continue
        while b"\r\n" not in buf:
            d = s.recv(65536)
            if not d:
                return
            buf += d
        line, rest = buf.split(b"\r\n", 1)
        n = int(line.split(b";")[0], 16)
        if n == 0:
            return
        while len(rest) < n + 2:
            d = s.recv(65536)
            if not d:
                return
            rest += d
        yield rest[:n]
        buf = rest[n + 2:]


def jpeg_size(j):
    i = 2
    while i < len(j):
        if j[i] != 0xFF:
            return None
        m = j[i + 1]
        ln = struct.unpack(">H", j[i + 2:i + 4])[0]
        if m in (0xC0, 0xC1, 0xC2):
            h, w = struct.unpack(">HH", j[i + 5:i + 9])
            return w, h
        i += 2 + ln
    return None


def fps(port, seconds, query=""):
    s = http_get_stream(port, "/api/v1/live.mjpg" + query)
    s.settimeout(5)
    buf, times, states, size = b"", [], {}, None
    t0 = time.time()
    for data in dechunk_reader(s):
        buf += data
        while True:
            i = buf.find(b"\r\n\r\n")
            if i < 0:
                break
            head = buf[:i].decode("latin-1")
            ln = [l for l in head.split("\r\n") if l.lower().startswith("content-length:")]
            if not ln:
                buf = buf[i + 4:]
                continue
            n = int(ln[0].split(":")[1])
            if len(buf) < i + 4 + n + 2:
                break
            jpg = buf[i + 4:i + 4 + n]
            st = [l.split(":")[1].strip() for l in head.split("\r\n") if l.startswith("X-Facet-State")]
            states[st[0] if st else "?"] = states.get(st[0] if st else "?", 0) + 1
            size = size or jpeg_size(jpg)
            times.append(time.time())
            buf = buf[i + 4 + n + 2:]
        if time.time() - t0 > seconds:
            break
    s.close()
    t = times[1:]   # the first frame may be an old one
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 2 else 0
    print(json.dumps({"frames": len(times), "fps": round(rate, 2), "width": size and size[0],
                      "height": size and size[1], "states": states}))


def png16(path):
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    i, idat, w = 8, b"", 0
    while i < len(data):
        n = struct.unpack(">I", data[i:i + 4])[0]
        typ, body = data[i + 4:i + 8], data[i + 8:i + 8 + n]
        if typ == b"IHDR":
            w, h, depth, ctype = struct.unpack(">IIBB", body[:10])
            assert depth == 16 and ctype == 0, (depth, ctype)
        elif typ == b"IDAT":
            idat += body
        i += 12 + n
    raw = zlib.decompress(idat)
    stride, prev, px = 2 * w, bytearray(2 * w), []
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for x in range(stride):
            a = line[x - 2] if x >= 2 else 0
            b = prev[x]
            c = prev[x - 2] if x >= 2 else 0
            if f == 1:
                line[x] = (line[x] + a) & 255
            elif f == 2:
                line[x] = (line[x] + b) & 255
            elif f == 3:
                line[x] = (line[x] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[x] = (line[x] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        px.extend(struct.unpack(">%dH" % w, bytes(line)))
        prev = line
    return w, h, px


def pgm(path):
    data = open(path, "rb").read()
    parts, i = [], 0
    while len(parts) < 4:
        while data[i:i + 1].isspace():
            i += 1
        j = i
        while not data[j:j + 1].isspace():
            j += 1
        parts.append(data[i:j])
        i = j
    w, h, mx = int(parts[1]), int(parts[2]), int(parts[3])
    body = data[i + 1:]
    fmt = ">%dH" % (w * h) if mx > 255 else "%dB" % (w * h)
    return w, h, list(struct.unpack(fmt, body[:w * h * (2 if mx > 255 else 1)]))


def sse(port, seconds):
    s = http_get_stream(port, "/api/v1/events")
    s.settimeout(seconds)
    t0, buf = time.time(), b""
    try:
        for data in dechunk_reader(s):
            buf += data
            while b"\n\n" in buf:
                block, buf = buf.split(b"\n\n", 1)
                for line in block.split(b"\n"):
                    if line.startswith(b"event: "):
                        print(line[7:].decode(), flush=True)
            if time.time() - t0 > seconds:
                break
    except socket.timeout:
        pass
    s.close()


def load(port, sock, clients, seconds):
    stop = time.time() + seconds
    counts = {"ok": 0, "err": 0}
    lock = threading.Lock()

    def client():
        ok = err = 0
        s = None
        while time.time() < stop:
            try:
                if s is None:
                    s = socket.create_connection(("127.0.0.1", port), timeout=10)
                s.sendall(b"GET /api/v1/status HTTP/1.1\r\nHost: x\r\n\r\n")
                buf = b""
                while b"\r\n\r\n" not in buf:
                    buf += s.recv(65536)
                head, body = buf.split(b"\r\n\r\n", 1)
                n = int([l for l in head.split(b"\r\n") if l.lower().startswith(b"content-length")][0]
                        .split(b":")[1])
                while len(body) < n:
                    body += s.recv(65536)
                ok += head.startswith(b"HTTP/1.1 200")
                time.sleep(0.1)   # a polling page: 10 requests per second
            except Exception:
                err += 1
                s = None
                time.sleep(0.05)
        with lock:
            counts["ok"] += ok
            counts["err"] += err

    live = {"frames": 0}

    def viewer():
        s = http_get_stream(port, "/api/v1/live.mjpg")
        s.settimeout(5)
        try:
            for data in dechunk_reader(s):
                live["frames"] += data.count(b"--facetframe")
                if time.time() > stop:
                    break
        except Exception:
            pass

    measured = {"n": 0}

    def measurer():
        while time.time() < stop - 1:
            r = request(sock, {"cmd": "measure", "sample": "load", "wait": True}, 600)
            measured["n"] += bool(r.get("ok"))

    threads = [threading.Thread(target=client) for _ in range(clients)]
    threads += [threading.Thread(target=viewer), threading.Thread(target=measurer)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    print(json.dumps({"http_ok": counts["ok"], "http_err": counts["err"],
                      "live_frames": live["frames"], "measurements": measured["n"]}))


def probe(sock, seconds):
    lat, states = [], {}
    stop = time.time() + seconds
    while time.time() < stop:
        t0 = time.perf_counter()
        r = request(sock, {"cmd": "status"})
        lat.append((time.perf_counter() - t0) * 1000)
        states[r.get("state")] = states.get(r.get("state"), 0) + 1
        time.sleep(0.01)
    lat.sort()
    p = lambda q: lat[min(len(lat) - 1, int(q * len(lat)))]
    print(json.dumps({"samples": len(lat), "p50_ms": round(p(0.5), 2), "p99_ms": round(p(0.99), 2),
                      "max_ms": round(lat[-1], 2), "states": states}))


def main():
    cmd = sys.argv[1]
    if cmd == "fps":
        fps(int(sys.argv[2]), float(sys.argv[3]), sys.argv[4] if len(sys.argv) > 4 else "")
    elif cmd == "snapshot-equal":
        w, h, a = png16(sys.argv[2])
        rd = pgm if sys.argv[3].endswith(".pgm") else png16
        w2, h2, b = rd(sys.argv[3])
        same = (w, h) == (w2, h2) and a == b
        print("size %dx%d vs %dx%d, max %d, %s" % (w, h, w2, h2, max(a), "equal" if same else "DIFFERENT"))
        return 0 if same else 1
    elif cmd == "sse":
        sse(int(sys.argv[2]), float(sys.argv[3]))
    elif cmd == "probe":
        probe(sys.argv[2], float(sys.argv[3]))
    elif cmd == "load":
        load(int(sys.argv[2]), sys.argv[3], int(sys.argv[4]), float(sys.argv[5]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

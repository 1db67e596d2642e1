#!/usr/bin/env python3
"""Hostile clients for tests/t_hostile_daemon.sh. Each prints one
JSON object with what it measured.

  badreply SOCK       replies that used to be unbuildable (a UTF-8 character
                      cut by the truncation), each pipelined before a status
  dribble SOCK SECS   one client sending a space every 0.2 s (no newline) and
                      one sending a status request every 0.3 s, for SECS:
                      which of them the daemon closed, and when
  flood SOCK N SECS   N connections dribbling a byte each every 0.5 s; after
                      SECS of it, five new clients ask for status: their
                      latencies, and how many of the N the daemon closed
  abort SOCK          a measurement aborted as soon as it started: ms to idle
  img KIND OUT W H    a hostile image file (no output): png-extra-data,
                      png-too-much-data, png-bomb-header (IHDR of WxH 16-bit,
                      then only a sliver of IDAT), tiff-palette-nocmap,
                      tiff-two-pages, pgm-maxval-255-16bit
"""
import errno
import json
import os
import resource
import selectors
import socket
import struct
import sys
import time
import zlib


def connect(path, timeout=5.0):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    s.connect(path)
    return s


def read_lines(s, n, timeout=5.0):
    """Up to n reply lines (fewer when the daemon closes or goes silent)."""
    buf = b""
    end = time.monotonic() + timeout
    while buf.count(b"\n") < n and time.monotonic() < end:
        s.settimeout(max(0.01, end - time.monotonic()))
        try:
            d = s.recv(65536)
        except socket.timeout:
            break
        if not d:
            break
        buf += d
    return [ln for ln in buf.split(b"\n") if ln][:n]


def parse(line):
    try:
        return json.loads(line)
    except ValueError:
        return {"unparsable": line.decode("latin-1")}


def badreply(path):
    e = "\u00e9"
    cases = {
        # D1: "%.64s" cut the 32nd e-acute in half
        "unknown_cmd": '{"cmd":"a' + e * 40 + '"}',
        # the 640-byte buffer of the lights error cut a character in half
        "light_name": '{"cmd":"lights","on":"' + e * 400 + '"}',
        "light_name_odd": '{"cmd":"lights","on":"x' + e * 400 + '"}',
        "measure_sample": '{"cmd":"measure","sample":"' + "\u0001" * 3 + '"}',
    }
    out = {}
    for k, req in cases.items():
        s = connect(path)
        s.sendall((req + "\n" + '{"cmd":"status"}\n').encode())
        lines = read_lines(s, 2)
        s.close()
        out[k] = [parse(ln) for ln in lines]
    return out


def sent(s, data):
    try:
        s.send(data)
        return True
    except OSError:
        return False


def dribble(path, secs):
    slow = connect(path)
    chatty = connect(path)
    slow.setblocking(False)
    chatty.setblocking(False)
    t0 = time.monotonic()
    slow_closed = chatty_closed = None
    chatty_replies = 0
    next_slow = next_chatty = t0
    while time.monotonic() - t0 < secs:
        now = time.monotonic()
        if slow_closed is None and now >= next_slow:
            slow_closed = None if sent(slow, b" ") else now - t0
            next_slow += 0.2
        if chatty_closed is None and now >= next_chatty:
            chatty_closed = None if sent(chatty, b'{"cmd":"status"}\n') else now - t0
            next_chatty += 0.3
        for s, name in ((slow, "slow"), (chatty, "chatty")):
            try:
                d = s.recv(65536)
                if d == b"":
                    if name == "slow" and slow_closed is None:
                        slow_closed = time.monotonic() - t0
                    if name == "chatty" and chatty_closed is None:
                        chatty_closed = time.monotonic() - t0
                elif name == "chatty":
                    chatty_replies += d.count(b"\n")
            except BlockingIOError:
                pass
            except OSError:
                if name == "slow" and slow_closed is None:
                    slow_closed = time.monotonic() - t0
        time.sleep(0.02)
    return {"slow_closed_s": slow_closed, "chatty_closed_s": chatty_closed,
            "chatty_replies": chatty_replies}


def status_latency(path):
    t = time.monotonic()
    try:
        s = connect(path, 5.0)
        s.sendall(b'{"cmd":"status"}\n')
        lines = read_lines(s, 1, 5.0)
        s.close()
    except OSError:   # refused, or no accept within 5 s: not answered
        lines = []
    ok = bool(lines) and parse(lines[0]).get("ok") is True
    return (time.monotonic() - t) * 1000.0, ok


def flood(path, n, secs):
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, n + 200), hard))
    sel = selectors.DefaultSelector()
    socks = []
    pending = 0
    for _ in range(n):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.setblocking(False)
        try:
            s.connect(path)
        except BlockingIOError:
            pending += 1      # in the listen backlog
        except OSError as e:
            if e.errno != errno.EAGAIN:
                raise
            pending += 1
        socks.append(s)
        sel.register(s, selectors.EVENT_READ)
    closed = set()
    t0 = time.monotonic()
    nxt = t0
    while time.monotonic() - t0 < secs:
        if time.monotonic() >= nxt:
            for s in socks:
                if s not in closed:
                    try:
                        s.send(b" ")
                    except OSError:
                        closed.add(s)
            nxt += 0.5
        for key, _ in sel.select(0.05):
            try:
                if key.fileobj.recv(4096) == b"":
                    closed.add(key.fileobj)
                    sel.unregister(key.fileobj)
            except OSError:
                closed.add(key.fileobj)
                sel.unregister(key.fileobj)
    lat = []
    oks = 0
    for _ in range(5):
        ms, ok = status_latency(path)
        lat.append(round(ms, 1))
        oks += ok
    for s in socks:
        s.close()
    return {"connections": n, "closed_by_daemon": len(closed), "status_ms": lat,
            "status_ok": oks, "worst_ms": max(lat)}


def png_chunk(kind, data):
    return (struct.pack(">I", len(data)) + kind + data +
            struct.pack(">I", zlib.crc32(kind + data) & 0xffffffff))


def png_grey(w, h, depth, rows, extra_idat=b""):
    ihdr = struct.pack(">IIBBBBB", w, h, depth, 0, 0, 0, 0)
    out = b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", rows)
    if extra_idat:
        out += png_chunk(b"IDAT", extra_idat)
    return out + png_chunk(b"IEND", b"")


def tiff_ifd(entries, next_off):
    b = struct.pack("<H", len(entries))
    for tag, typ, val in sorted(entries):
        b += struct.pack("<HHI", tag, typ, 1) + (struct.pack("<HH", val, 0) if typ == 3 else struct.pack("<I", val))
    return b + struct.pack("<I", next_off)


def tiff_grey8(w, h, photometric, pages):
    # header, then per page: pixels, IFD
    out = bytearray(b"II*\x00" + struct.pack("<I", 0))
    prev_next = 4
    for _ in range(pages):
        pix_off = len(out)
        out += bytes((x * 7) & 0xff for x in range(w * h))
        if len(out) % 2:
            out += b"\x00"
        ifd_off = len(out)
        struct.pack_into("<I", out, prev_next, ifd_off)
        ents = [(256, 3, w), (257, 3, h), (258, 3, 8), (259, 3, 1), (262, 3, photometric),
                (273, 4, pix_off), (277, 3, 1), (278, 3, h), (279, 4, w * h)]
        out += tiff_ifd(ents, 0)
        prev_next = len(out) - 4
    return bytes(out)


def img(kind, path, w, h):
    rows8 = b"".join(b"\x00" + bytes(x & 0xff for x in range(w)) for _ in range(h)) if w * h < 1 << 22 else b""
    if kind == "png-extra-data":        # the image, then a second zlib stream
        data = png_grey(w, h, 8, zlib.compress(rows8), zlib.compress(b"\x00" * 64))
    elif kind == "png-too-much-data":   # one row more than the header says
        data = png_grey(w, h, 8, zlib.compress(rows8 + b"\x00" + bytes(w)))
    elif kind == "png-bomb-header":     # declares w x h 16-bit; a sliver follows
        co = zlib.compressobj()
        data = png_grey(w, h, 16, co.compress(b"\x00" * (2 * w + 1) * 4) + co.flush(zlib.Z_SYNC_FLUSH))
    elif kind == "tiff-palette-nocmap":
        data = tiff_grey8(w, h, 3, 1)
    elif kind == "tiff-two-pages":
        data = tiff_grey8(w, h, 1, 2)
    elif kind == "pgm-maxval-255-16bit":
        data = b"P5\n%d %d\n255\n" % (w, h) + bytes(2 * w * h)
    else:
        raise SystemExit("unknown image kind " + kind)
    with open(path, "wb") as f:
        f.write(data)


def request(path, obj):
    s = connect(path)
    s.sendall((json.dumps(obj) + "\n").encode())
    lines = read_lines(s, 1)
    s.close()
    return parse(lines[0]) if lines else {}


def abort_timing(path):
    """measure (no wait), abort as soon as it runs, then status every 10 ms
    until idle: milliseconds from the abort request to idle."""
    r = request(path, {"cmd": "measure", "wait": False, "sample": "abort-me"})
    t = time.monotonic()
    a = request(path, {"cmd": "abort"})
    st = {}
    while time.monotonic() - t < 10:
        st = request(path, {"cmd": "status"})
        if st.get("state") == "idle":
            break
        time.sleep(0.01)
    last = st.get("last") or {}
    return {"measure_ok": r.get("ok"), "aborted": a.get("aborted"),
            "idle_ms": round((time.monotonic() - t) * 1000.0, 1), "state": st.get("state"),
            "last_id": last.get("id"), "measure_id": r.get("id"),
            "last_aborted": last.get("aborted")}


def main():
    cmd = sys.argv[1]
    if cmd == "badreply":
        res = badreply(sys.argv[2])
    elif cmd == "dribble":
        res = dribble(sys.argv[2], float(sys.argv[3]))
    elif cmd == "flood":
        res = flood(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))
    elif cmd == "abort":
        res = abort_timing(sys.argv[2])
    elif cmd == "img":
        img(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]))
        return 0
    else:
        print(__doc__, file=sys.stderr)
        return 2
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())

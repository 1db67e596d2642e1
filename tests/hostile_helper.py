#!/usr/bin/env python3
"""Hostile clients for tests/t_hostile_daemon.sh (issue 14). Each prints one
JSON object with what it measured.

  badreply SOCK       replies that used to be unbuildable (a UTF-8 character
                      cut by the truncation), each pipelined before a status
  dribble SOCK SECS   one client sending a space every 0.2 s (no newline) and
                      one sending a status request every 0.3 s, for SECS:
                      which of them the daemon closed, and when
  flood SOCK N SECS   N connections dribbling a byte each every 0.5 s; after
                      SECS of it, five new clients ask for status: their
                      latencies, and how many of the N the daemon closed
"""
import errno
import json
import os
import resource
import selectors
import socket
import sys
import time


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
            try:
                slow.send(b" ")
            except OSError:
                slow_closed = now - t0
            next_slow += 0.2
        if chatty_closed is None and now >= next_chatty:
            try:
                chatty.send(b'{"cmd":"status"}\n')
            except OSError:
                chatty_closed = now - t0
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
    s = connect(path, 5.0)
    s.sendall(b'{"cmd":"status"}\n')
    lines = read_lines(s, 1, 5.0)
    s.close()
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


def main():
    cmd = sys.argv[1]
    if cmd == "badreply":
        res = badreply(sys.argv[2])
    elif cmd == "dribble":
        res = dribble(sys.argv[2], float(sys.argv[3]))
    elif cmd == "flood":
        res = flood(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))
    else:
        print(__doc__, file=sys.stderr)
        return 2
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())

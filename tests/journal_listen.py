#!/usr/bin/env python3
"""Plays journald's native socket for tests/t_log_journal.sh.

  journal_listen.py SOCKET OUT

Binds a datagram socket at SOCKET and appends each entry it receives to
OUT as one JSON object per line ({"MESSAGE": ..., "PRIORITY": ..., ...}).
Entries follow the native journal protocol: lines KEY=VALUE, or KEY, a
newline, a 64-bit little-endian length and that many bytes (values with
newlines). A large entry arrives as a memfd passed with SCM_RIGHTS.
Runs until killed.
"""
import array
import json
import os
import socket
import struct
import sys


def parse(data):
    fields, i = {}, 0
    while i < len(data):
        nl = data.index(b"\n", i)
        line = data[i:nl]
        if b"=" in line:
            k, v = line.split(b"=", 1)
            i = nl + 1
        else:
            k = line
            (n,) = struct.unpack("<Q", data[nl + 1:nl + 9])
            v = data[nl + 9:nl + 9 + n]
            i = nl + 9 + n + 1
        fields[k.decode()] = v.decode("utf-8", "replace")
    return fields


def main():
    path, out = sys.argv[1], sys.argv[2]
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    with open(out, "a") as f:
        while True:
            fds = array.array("i")
            data, anc, _, _ = s.recvmsg(1 << 20, socket.CMSG_SPACE(4 * fds.itemsize))
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
                    fds.frombytes(payload[:len(payload) - len(payload) % fds.itemsize])
            for fd in fds:
                with os.fdopen(fd, "rb") as m:
                    data = m.read()
            f.write(json.dumps(parse(data)) + "\n")
            f.flush()


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""pty_run.py OUT PROGRAM [ARGS...]: runs PROGRAM on a pseudo-terminal (its
stdin, stdout and stderr), writes everything it printed to OUT and exits
with its exit status. For the tests of what facet and facetd do on a
terminal (tests/t_cli.sh, tests/t_log_journal.sh)."""
import os
import pty
import sys


def main():
    out, argv = sys.argv[1], sys.argv[2:]
    pid, fd = pty.fork()
    if pid == 0:
        os.execv(argv[0], argv)
    data = b""
    while True:
        try:
            chunk = os.read(fd, 4096)
        except OSError:   # EIO: the child closed the terminal
            break
        if not chunk:
            break
        data += chunk
    _, status = os.waitpid(pid, 0)
    with open(out, "wb") as f:
        f.write(data)
    sys.exit(os.waitstatus_to_exitcode(status))


if __name__ == "__main__":
    main()

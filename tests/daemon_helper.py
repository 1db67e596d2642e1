#!/usr/bin/env python3
"""Helpers for the facetd shell tests (tests/t_daemon*.sh).

  gen DIR W H SIGMA_DEG [EXPOSURE_US]  a replay frame set DIR/frames (SPEC section 5, PGM frames
                             rendered with the Torrance-Sparrow model of SPEC section 2)
                             and DIR/bench.inc, the [camera]/[sample]/[light] part of a
                             facet.conf that replays it
  req SOCK JSON              one request, prints the reply line
  latency SOCK               starts a measurement and polls status every 10 ms until
                             it is done; prints worst/mean latency per state (JSON)
  concurrent SOCK N          N simultaneous status clients while a measurement runs
  abuse SOCK                 garbage, oversized, half-written, abandoned connections
  notify-listen PATH OUT SECONDS   plays systemd's NOTIFY_SOCKET, one datagram per line
  soak SOCK N PID            N measurements back to back; RSS and fd count of PID
"""
import json
import math
import os
import socket
import sys
import time


def render(outdir, w, h, sigma_deg, exposure_us=10000.0):
    import numpy as np
    fx = fy = 600.0
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    cam_pos = np.array([0.0, 0.0, 300.0])
    fnum = 4.0
    eta = 1.5
    sig = math.radians(sigma_deg)
    # Lights: five near the camera (specular highlights inside the view),
    # three far out (diffuse), all point sources.
    lights = []
    for i in range(5):
        a = 2 * math.pi * i / 5
        lights.append((25 * math.cos(a), 25 * math.sin(a), 290.0))
    for i in range(3):
        a = 2 * math.pi * i / 3 + 0.4
        lights.append((150 * math.cos(a), 150 * math.sin(a), 200.0))
    # Pixel rays: camera looks down -z, image x = world x, image y = world -y
    # (up = 0,1,0 points to the top of the frame).
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    px = (u - cx) / fx * 300.0
    py = -(v - cy) / fy * 300.0
    P = np.stack([px, py, np.zeros_like(px)], axis=-1)
    n = np.array([0.0, 0.0, 1.0])
    V = cam_pos - P
    V /= np.linalg.norm(V, axis=-1, keepdims=True)
    dirs = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)
    cosg = 1.0 / np.linalg.norm(dirs, axis=-1)
    camf = math.pi / 4 * (1 / fnum) ** 2 * cosg ** 4
    c = 1.0 / (sig * math.sqrt(math.pi / 2) * math.erf(math.pi / (2 * math.sqrt(2) * sig)))
    # DN/s scale: about 2500 DN at the highlight whatever the exposure.
    kd, ks = 8.0e10 * 10000.0 / exposure_us, 5.0e12 * 10000.0 / exposure_us
    tag = "e%d" % exposure_us
    frames = [("dark-%s-0.pgm" % tag, None, np.zeros((h, w)))]
    for j, lp in enumerate(lights):
        L = np.array(lp) - P
        r2 = np.sum(L * L, -1)
        L /= np.sqrt(r2)[..., None]
        E = 1.0 / r2
        H = L + V
        H /= np.linalg.norm(H, axis=-1, keepdims=True)
        nl, nv, nh = L @ n, V @ n, H @ n
        vh = np.sum(V * H, -1)
        lh = np.sum(L * H, -1)
        alpha = np.arccos(np.clip(nh, -1, 1))
        ci = lh
        st2 = 1 - ci ** 2
        ct = np.sqrt(1 - st2 / eta ** 2)
        rs = (ci - eta * ct) / (ci + eta * ct)
        rp = (eta * ci - ct) / (eta * ci + ct)
        F = (rs ** 2 + rp ** 2) / 2
        G = np.minimum(1, np.minimum(2 * nh * nv / vh, 2 * nh * nl / vh))
        I = camf * E * (kd * nl + ks * c * F * G / (4 * nv) * np.exp(-alpha ** 2 / (2 * sig ** 2)))
        I = np.where(nl > 0, I, 0.0)
        dn = I * exposure_us * 1e-6
        frames.append(("L%d-%s-0.pgm" % (j + 1, tag), "L%d" % (j + 1), dn))
    fdir = os.path.join(outdir, "frames")
    os.makedirs(fdir, exist_ok=True)
    peak = max(float(f[2].max()) for f in frames)
    if peak > 4000:
        raise SystemExit("render: peak %.0f DN saturates; lower kd/ks" % peak)
    manifest = {"format": "facet-frameset/1", "width": w, "height": h, "bit_depth": 12, "frames": []}
    for i, (name, light, dn) in enumerate(frames):
        q = np.clip(np.rint(dn + 20.0), 0, 4095).astype(">u2")   # 20 DN offset, dark too
        with open(os.path.join(fdir, name), "wb") as f:
            f.write(b"P5\n%d %d\n4095\n" % (w, h))
            f.write(q.tobytes())
        manifest["frames"].append({"file": name, "light": light, "exposure_us": exposure_us,
                                   "gain_db": 0, "timestamp_ns": i * 33000000})
    with open(os.path.join(fdir, "frameset.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    cam = ("[camera]\ndriver = replay\ndevice = frames\nwidth = %d\nheight = %d\n"
           "pixel_format = mono16\nbit_depth = 12\nexposures_us = %r\n"
           "fx = %r\nfy = %r\ncx = %r\ncy = %r\nf_number = %r\n"
           "position = 0, 0, 300\nlook_at = 0, 0, 0\nup = 0, 1, 0\n\n"
           "[sample]\nrefractive_index = %r\nextinction = 0\n\n" % (w, h, exposure_us, fx, fy, cx, cy, fnum, eta))
    for j, lp in enumerate(lights):
        cam += "[light L%d]\nposition = %r, %r, %r\nintensity = 1\n\n" % ((j + 1,) + lp)
    cam += "[acquisition]\nlight_driver = sim\nsettle_ms = 0\ndark_frames = true\n\n"
    cam += "[fit]\nsigma_min_deg = 0.5\nsigma_max_deg = 30\nmin_samples = 4\n\n"
    with open(os.path.join(outdir, "bench.inc"), "w") as f:
        f.write(cam)
    # The frame set's own configuration (SPEC section 5): replays itself.
    with open(os.path.join(fdir, "facet.conf"), "w") as f:
        f.write(cam.replace("device = frames", "device = .") +
                "[output]\ndirectory = /tmp\n")


def connect(path, timeout=10.0):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    s.connect(path)
    return s


def recv_line(s):
    buf = b""
    while b"\n" not in buf:
        d = s.recv(65536)
        if not d:
            break
        buf += d
    return buf.split(b"\n", 1)[0]


def request(path, obj, timeout=10.0):
    s = connect(path, timeout)
    try:
        s.sendall((json.dumps(obj) + "\n").encode())
        line = recv_line(s)
        return json.loads(line) if line else None
    finally:
        s.close()


def latency(path):
    r = request(path, {"cmd": "measure", "wait": False, "sample": "latency"})
    if not r or not r.get("ok"):
        print(json.dumps({"error": "measure refused", "reply": r}))
        return 1
    mid = r["id"]
    stats = {}
    t_end = time.time() + 60
    done = None
    while time.time() < t_end:
        t0 = time.monotonic()
        st = request(path, {"cmd": "status"})
        dt = (time.monotonic() - t0) * 1000
        s = stats.setdefault(st["state"], [0, 0.0, 0.0])
        s[0] += 1
        s[1] += dt
        s[2] = max(s[2], dt)
        last = st.get("last")
        if last and last.get("id") == mid:
            done = last
            break
        time.sleep(0.01)
    out = {"id": mid, "done": done is not None, "ok": bool(done and done.get("ok")),
           "states": {k: {"n": v[0], "mean_ms": v[1] / v[0], "max_ms": v[2]} for k, v in stats.items()}}
    out["max_ms"] = max(v[2] for v in stats.values())
    print(json.dumps(out))
    return 0


def concurrent(path, n):
    r = request(path, {"cmd": "measure", "wait": False, "sample": "conc"})
    if not r or not r.get("ok"):
        print(json.dumps({"error": "measure refused", "reply": r}))
        return 1
    socks = [connect(path, 20.0) for _ in range(n)]
    t0 = time.monotonic()
    for s in socks:
        s.sendall(b'{"cmd":"status"}\n')
    ok = 0
    states = {}
    for s in socks:
        line = recv_line(s)
        try:
            rep = json.loads(line)
            if rep.get("ok"):
                ok += 1
                states[rep["state"]] = states.get(rep["state"], 0) + 1
        except ValueError:
            pass
        s.close()
    el = (time.monotonic() - t0) * 1000
    # Wait for the measurement to end so the next test starts idle.
    for _ in range(600):
        st = request(path, {"cmd": "status"})
        if st["last"] and st["last"]["id"] == r["id"]:
            break
        time.sleep(0.05)
    print(json.dumps({"answered": ok, "clients": n, "ms": el, "states": states}))
    return 0


def abuse(path):
    res = {}

    def reply_to(data, shut=True):
        s = connect(path)
        s.sendall(data)
        if shut:
            s.shutdown(socket.SHUT_WR)
        line = recv_line(s)
        s.close()
        try:
            return json.loads(line)
        except ValueError:
            return {"unparsable": line.decode("latin-1")}

    res["garbage"] = reply_to(b"this is not json\n")
    res["binary"] = reply_to(bytes(range(1, 256)) + b"\n")
    res["array"] = reply_to(b"[1,2,3]\n")
    res["nocmd"] = reply_to(b'{"sample":"x"}\n')
    res["unknown"] = reply_to(b'{"cmd":"selfdestruct"}\n')
    res["badtype"] = reply_to(b'{"cmd":"measure","sample":42}\n')
    res["dup"] = reply_to(b'{"cmd":"status","cmd":"abort"}\n')
    res["nonl_eof"] = reply_to(b'{"cmd":"status"}')       # last line ended by EOF
    res["pipelined"] = None
    s = connect(path)
    s.sendall(b'{"cmd":"status"}\n' * 50)
    got = 0
    buf = b""
    while got < 50:
        d = s.recv(65536)
        if not d:
            break
        buf += d
        got = buf.count(b"\n")
    s.close()
    res["pipelined"] = got
    # Oversized: 70 KiB without a newline -> error reply, then closed.
    s = connect(path)
    try:
        s.sendall(b"x" * (70 * 1024))
    except OSError:
        pass
    try:
        line = recv_line(s)
    except ConnectionResetError:
        line = b""
    try:
        rest = s.recv(10)
    except ConnectionResetError:
        rest = b""     # closed with our unread bytes still queued: a reset
    s.close()
    res["oversized"] = json.loads(line) if line else None
    res["oversized_closed"] = rest == b""
    # Half-written and abandoned connections, left open while others are served.
    held = []
    for i in range(30):
        h = connect(path)
        h.sendall(b'{"cmd":"sta')
        held.append(h)
    for i in range(30):
        held.append(connect(path))
    t0 = time.monotonic()
    st = request(path, {"cmd": "status"})
    res["status_with_held_ms"] = (time.monotonic() - t0) * 1000
    res["status_with_held_ok"] = bool(st and st.get("ok"))
    res["clients_while_held"] = st["counters"]["clients"] if st else -1
    # A client that hangs up right after sending.
    s = connect(path)
    s.sendall(b'{"cmd":"status"}\n')
    s.close()
    res["held"] = held
    return res


def main():
    cmd = sys.argv[1]
    if cmd == "gen":
        render(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]),
               float(sys.argv[6]) if len(sys.argv) > 6 else 10000.0)
        return 0
    if cmd == "req":
        print(json.dumps(request(sys.argv[2], json.loads(sys.argv[3]), 600.0)))
        return 0
    if cmd == "latency":
        return latency(sys.argv[2])
    if cmd == "concurrent":
        return concurrent(sys.argv[2], int(sys.argv[3]))
    if cmd == "abuse":
        idle_s = float(sys.argv[3]) if len(sys.argv) > 3 else 0
        res = abuse(sys.argv[2])
        held = res.pop("held")
        if idle_s:
            time.sleep(idle_s)     # the daemon's idle timeout should drop them
            st = request(sys.argv[2], {"cmd": "status"})
            res["clients_after_idle"] = st["counters"]["clients"]
            closed = 0
            for h in held:
                h.settimeout(0.5)
                try:
                    if h.recv(10) == b"":
                        closed += 1
                except OSError:
                    pass
            res["held_closed_by_daemon"] = closed
        for h in held:
            h.close()
        print(json.dumps(res))
        return 0
    if cmd == "notify-listen":
        path, out, secs = sys.argv[2], sys.argv[3], float(sys.argv[4])
        s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        s.bind(path)
        s.settimeout(0.2)
        t_end = time.time() + secs
        with open(out, "w") as f:
            while time.time() < t_end:
                try:
                    d = s.recv(4096)
                except socket.timeout:
                    continue
                f.write("%.3f %s\n" % (time.time(), d.decode().replace("\n", "|")))
                f.flush()
        return 0
    if cmd == "soak":
        path, n, pid = sys.argv[2], int(sys.argv[3]), int(sys.argv[4])

        def probe():
            with open("/proc/%d/status" % pid) as f:
                rss = [int(l.split()[1]) for l in f if l.startswith("VmRSS:")][0]
            return rss, len(os.listdir("/proc/%d/fd" % pid))
        samples = []
        fails = 0
        t0 = time.monotonic()
        for i in range(n):
            r = request(path, {"cmd": "measure", "sample": "soak", "wait": True}, 60.0)
            if not r or not r.get("ok"):
                fails += 1
                if fails < 3:
                    sys.stderr.write("soak: measurement %d: %s\n" % (i, r))
            if i % 10 == 9:
                # Let the loop close the connection that just ended first.
                time.sleep(0.05)
                samples.append(probe())
        el = time.monotonic() - t0
        print(json.dumps({"n": n, "failed": fails, "seconds": el, "rss_kb": [s[0] for s in samples],
                          "fds": [s[1] for s in samples]}))
        return 0
    sys.stderr.write(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main())

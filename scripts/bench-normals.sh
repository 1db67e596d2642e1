#!/bin/sh
# make bench, part 2: the cost of fit_normals against the planar fit of the
# same frame set, whole `facet fit` process (decode, merge, fit, outputs).
#
# A 612x512 glossy sphere (sigma 2.5 deg, radius 7.2 mm = 72 pixels) on a
# plane, orthographic camera looking straight down, 96 distant lights over
# the hemisphere (zenith angles up to 80 deg, equal solid angle each), 16-bit,
# two exposures, shot and read noise, rendered by `facet render --sphere`;
# a [sample] mask of the sphere's silhouette leaves ~16 k pixels to fit.
# `facet fit` runs planar and with fit_normals = true, alternately, RUNS
# times each; prints the median CPU time (user + system) and wall time of
# each and the ratio of the CPU times.
#
# usage: bench-normals.sh [BUILD]   (BENCH_DIR, RUNS, FACET override the defaults)
set -eu
BUILD=${1:-build}
work=${BENCH_DIR:-$BUILD/bench}/normals96
runs=${RUNS:-3}
facet=${FACET:-$BUILD/facet}
rm -rf "$work"
mkdir -p "$work"

/usr/bin/python3 - "$work" <<'EOF'
import math, sys
work = sys.argv[1]
w, h, n_lights, radius_px = 612, 512, 96, 72
conf = ["[camera]", "driver = replay", "device = .", "width = %d" % w, "height = %d" % h,
        "pixel_format = mono16", "bit_depth = 16", "exposures_us = 2000, 20000",
        "frames_per_exposure = 1", "read_noise_dn = 3", "electrons_per_dn = 2",
        "fx = 1000", "fy = 1000", "cx = %g" % ((w - 1) / 2), "cy = %g" % ((h - 1) / 2),
        "f_number = 4", "projection = orthographic", "pixel_mm = 0.1",
        "position = 0, 0, 300", "look_at = 0, 0, 0", "up = 0, 1, 0",
        "", "[sample]", "refractive_index = 1.5", "extinction = 0", "mask = mask.pgm",
        "", "[acquisition]", "light_driver = sim", "settle_ms = 0", "dark_frames = true",
        "", "[fit]", "sigma_min_deg = 0.5", "sigma_max_deg = 30", "min_samples = 8",
        "fit_normals = @NORMALS@"]
zmax, ga = math.radians(80), math.pi * (3 - math.sqrt(5))
for i in range(n_lights):
    cz = 1 - (1 - math.cos(zmax)) * (i + 0.5) / n_lights
    sz = math.sqrt(1 - cz * cz)
    conf += ["", "[light L%d]" % (i + 1),
             "direction = %.12f, %.12f, %.12f" % (sz * math.cos(ga * i), sz * math.sin(ga * i), cz),
             "intensity = %.9g" % (1e6 / 400.0 ** 2 * (1 + 0.05 * math.sin(1.7 * i)))]
text = "\n".join(conf) + "\n"
for name, val in (("planar", "false"), ("normals", "true")):
    open("%s/%s.conf" % (work, name), "w").write(text.replace("@NORMALS@", val))
# The sphere's silhouette: the camera looks down the sphere's axis, so it
# is the disk of radius R / pixel_mm around the principal point (one pixel
# in from the rim, where a pixel would also see the plane).
cx, cy, r2 = (w - 1) / 2, (h - 1) / 2, (radius_px - 1) ** 2
rows = bytes(255 if (x - cx) ** 2 + (y - cy) ** 2 <= r2 else 0 for y in range(h) for x in range(w))
with open("%s/mask.pgm" % work, "wb") as f:
    f.write(b"P5\n%d %d\n255\n" % (w, h) + rows)
print("bench: normals96: %dx%d, %d lights, sphere radius %d px, %d masked pixels"
      % (w, h, n_lights, radius_px, sum(1 for b in rows if b)))
EOF

"$facet" render -c "$work/planar.conf" -o "$work/set" --sphere 7.2 --sigma-deg 2.5 --kd 400000 \
	--ks 8000000 --noise --seed 7 --truth >/dev/null 2>"$work/render.log"

/usr/bin/python3 - "$facet" "$work" "$runs" <<'EOF'
import resource, shutil, subprocess, sys, time
facet, work, runs = sys.argv[1], sys.argv[2], int(sys.argv[3])
cpu = {"planar": [], "normals": []}
wall = {"planar": [], "normals": []}
for r in range(runs):
    for name in ("planar", "normals"):
        out = "%s/out-%s" % (work, name)
        shutil.rmtree(out, ignore_errors=True)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.monotonic()
        p = subprocess.run([facet, "fit", "-q", "-i", work + "/set", "-o", out,
                            "-c", "%s/%s.conf" % (work, name)], stdout=subprocess.PIPE,
                           stderr=open("%s/fit-%s.log" % (work, name), "w"))
        t1 = time.monotonic()
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if p.returncode != 0:
            sys.exit("bench: normals96: facet fit (%s) failed" % name)
        cpu[name].append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
        wall[name].append(t1 - t0)
med = lambda v: sorted(v)[len(v) // 2]
for name in ("planar", "normals"):
    print("bench: normals96: %-7s whole facet fit process: CPU %.2f s, wall %.2f s (median of %d; CPU runs %s)"
          % (name, med(cpu[name]), med(wall[name]), runs, " ".join("%.2f" % c for c in cpu[name])))
print("bench: normals96: fit_normals / planar CPU time: %.2f (load average %s)"
      % (med(cpu["normals"]) / med(cpu["planar"]), " ".join(open("/proc/loadavg").read().split()[:3])))
EOF

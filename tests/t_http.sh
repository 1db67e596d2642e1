#!/bin/bash
# facetd's HTTP API (docs/http.md) with curl against a replay facetd on
# 127.0.0.1: every endpoint, its errors and status codes, the headers, the
# token, the live view's rate at 640x480, events, metrics, shutdown.
. "$(dirname "$0")/daemon_lib.sh"
command -v curl >/dev/null || { echo "SKIP: curl not installed"; exit 77; }
HH="$PY $top/tests/http_helper.py"

# --- configuration checks ---------------------------------------------------
gen c 64 48 8
conf c a.conf "$(printf '\n[http]\nlisten = 0.0.0.0:8080\n')"
out=$("$FACETD" --check-config -c "$T/c/a.conf" 2>&1); rc=$?
check "--check-config: non-loopback listen without token_file rejected (rc $rc)" \
	rc_and $rc 1 re "$out" 'http\.listen: 0\.0\.0\.0:8080 is not a loopback address: token_file is required'
echo "0123456789abcdef-token" >"$T/c/tok"
conf c b.conf "$(printf '\n[http]\nlisten = 0.0.0.0:8080\ntoken_file = %s\n' "$T/c/tok")"
out=$("$FACETD" --check-config -c "$T/c/b.conf" 2>&1)
check "--check-config: non-loopback listen with token_file accepted ($out)" [ "$out" = "configuration OK" ]
conf c c.conf "$(printf '\n[http]\nlisten = [::1]:8080\n')"
out=$("$FACETD" --check-config -c "$T/c/c.conf" 2>&1)
check "--check-config: [::1] is loopback ($out)" [ "$out" = "configuration OK" ]
conf c d.conf "$(printf '\n[http]\nlisten = example.org:80\ntls_cert = x.pem\n')"
out=$("$FACETD" --check-config -c "$T/c/d.conf" 2>&1); rc=$?
check "--check-config: a host name is not HOST:PORT (rc $rc)" rc_and $rc 1 re "$out" 'http\.listen: "example\.org:80" is not HOST:PORT'
check "  and tls_cert needs tls_key" re "$out" 'tls_cert and tls_key go together'

# --- the daemon ------------------------------------------------------------------
gen b 640 480 8
port=$(free_port)
http_conf b f.conf "$port"
# A camera's frame period (30 ms, 18 frames): the measurement lasts long
# enough to be aborted while it records, however fast the fit is.
sed -i 's|^device = frames$|device = frames?period_ms=30|' "$T/b/f.conf"
start b f.conf || exit 1
U=http://127.0.0.1:$port
sock=$T/b/facetd.sock
code() { curl -s -o "$T/body" -w '%{http_code} %{content_type}' "$@"; }
hdr() { curl -s -D - -o /dev/null "$@" | tr -d '\r'; }

r=$(code "$U/"); check "GET / is the page ($r)" [ "$r" = "200 text/html; charset=utf-8" ]
h=$(hdr "$U/")
check "  with a strict Content-Security-Policy" re "$h" "Content-Security-Policy: default-src 'none'; script-src 'self'"
check "  nosniff, no referrer, no framing" re "$h" $'X-Content-Type-Options: nosniff.*Referrer-Policy: no-referrer.*X-Frame-Options: DENY'
check "  and no cookie" bash -c '! grep -qi "^set-cookie" <<<"$1"' _ "$h"
r=$(code "$U/app.js"); check "GET /app.js ($r)" [ "$r" = "200 text/javascript; charset=utf-8" ]
r=$(code --path-as-is "$U/../../etc/passwd"); check "GET /../../etc/passwd: 404 ($r)" re "$r" '^404 application/json'
r=$(code "$U/.hidden.js"); check "GET /.hidden.js: 404 ($r)" re "$r" '^404'
r=$(code "$U/nope.html"); check "GET /nope.html: 404 ($r)" re "$r" '^404'
r=$(code -X POST "$U/"); check "POST /: 405 ($r)" re "$r" '^405'

r=$(code "$U/api/v1/status"); st=$(cat "$T/body")
check "GET /api/v1/status: 200 JSON ($r)" [ "$r" = "200 application/json" ]
check "  state idle" [ "$(jget state <<<"$st")" = idle ]
h=$(hdr "$U/api/v1/status")
check "  Cache-Control: no-store" re "$h" 'Cache-Control: no-store'
ks=$($H req "$sock" '{"cmd":"status"}' | $PY -c 'import json,sys; print(sorted(json.load(sys.stdin)))')
kh=$($PY -c 'import json,sys; d=json.load(sys.stdin); d.pop("live"); print(sorted(d))' <<<"$st")
check "  the socket status object (same keys, plus live)" [ "$ks" = "$kh" ]
check "  live histogram has 64 bins" [ "$($PY -c 'import json,sys; print(len(json.load(sys.stdin)["live"]["histogram"]["bins"]))' <<<"$st")" = 64 ]
r=$(code -X POST "$U/api/v1/status"); check "POST /api/v1/status: 405 ($r)" re "$r" '^405 application/json'
check "  Allow named in the error" re "$(cat "$T/body")" '"ok":false,"error":"/api/v1/status: only GET"'
r=$(code "$U/api/v1/nope"); check "GET /api/v1/nope: 404 ($r)" re "$r" '^404'

# lights
r=$(code "$U/api/v1/lights"); check "GET /api/v1/lights: 200 ($r)" re "$r" '^200' && check "  lists L1..L8" re "$(cat "$T/body")" '"available":\["L1","L2",.*"L8"\]'
r=$(code -X POST -d '{"light":"L2"}' "$U/api/v1/lights"); check "POST lights L2: 200 ($r)" re "$r" '^200'
check "  L2 on" [ "$(jget lights <"$T/body")" = L2 ]
check "  socket status agrees" [ "$($H req "$sock" '{"cmd":"status"}' | jget lights)" = L2 ]
r=$(code -X POST -d '{"light":"nope"}' "$U/api/v1/lights"); check "POST lights nope: 404 ($r)" re "$r" '^404'
r=$(code -X POST -d '{"light":5}' "$U/api/v1/lights"); check "POST lights 5: 400 ($r)" re "$r" '^400'
r=$(code -X POST -d '{}' "$U/api/v1/lights"); check "POST lights without light: 400 ($r)" re "$r" '^400'
r=$(code -X POST -d '{"light":' "$U/api/v1/lights"); check "POST lights, broken JSON: 400 ($r)" re "$r" '^400'
r=$(code -X POST -d '[1]' "$U/api/v1/lights"); check "POST lights, not an object: 400 ($r)" re "$r" '^400'

# snapshot
r=$(code "$U/api/v1/snapshot.png?light=L2"); cp "$T/body" "$T/snap.png"
check "GET snapshot.png?light=L2: 200 image/png ($r)" [ "$r" = "200 image/png" ]
out=$($HH snapshot-equal "$T/snap.png" "$T/b/frames/L2-e10000-0.pgm")
check "  16-bit raw DN equal to the frame set's L2 frame ($out)" re "$out" 'equal$'
r=$(code "$U/api/v1/snapshot.png?light=L9"); check "snapshot.png?light=L9: 404 ($r)" re "$r" '^404'

# live view
out=$($HH fps "$port" 5)
fps=$(jget fps <<<"$out")
check "live.mjpg at 640x480 ($out)" [ "$(jget width <<<"$out")x$(jget height <<<"$out")" = 640x480 ]
check "  at least 10 frames per second ($fps)" $PY -c "import sys; sys.exit(0 if $fps >= 10 else 1)"
r=$(code "$U/api/v1/live.mjpg?overlay=bogus"); check "live.mjpg?overlay=bogus: 400 ($r)" re "$r" '^400'
h=$(timeout 1 curl -s -D - -o /dev/null "$U/api/v1/live.mjpg?overlay=saturation" | tr -d '\r')
check "  multipart/x-mixed-replace" re "$h" 'Content-Type: multipart/x-mixed-replace; boundary=facetframe'

# measure: 202, 409 while busy, abort
$HH sse "$port" 600 >"$T/events" &
sse_pid=$!
sleep 0.5
r=$(code -X POST -d '{"sample":"S1"}' "$U/api/v1/measure"); id=$(jget id <"$T/body")
check "POST measure: 202 with an id ($r, id $id)" rc_and 0 0 re "$r $id" '^202 application/json [0-9]+$'
r=$(code -X POST -d '{"sample":"S2"}' "$U/api/v1/measure")
check "  again while busy: 409 ($r)" re "$r" '^409'
check "  naming the running one" re "$(cat "$T/body")" "busy: measurement $id is running"
r=$(code -X POST -d '{"light":"L1"}' "$U/api/v1/lights"); check "  lights while measuring: 409 ($r)" re "$r" '^409'
out=$($HH fps "$port" 2.5)
check "  live view paused, labelled, during it ($out)" re "$out" '"paused": [1-9]'
wait_state "$sock" idle 600
check "  ends ok" [ "$($H req "$sock" '{"cmd":"status"}' | jget last.ok)" = true ]
r=$(code -X POST -d '{"sample":"S2"}' "$U/api/v1/measure"); id2=$(jget id <"$T/body")
wait_state "$sock" measuring 200
r=$(code -X POST "$U/api/v1/abort"); check "POST abort: 200 aborted true ($r)" rc_and 0 0 re "$r $(cat "$T/body")" '^200 .*"aborted":true'
wait_state "$sock" idle 600
check "  measurement $id2 aborted" [ "$($H req "$sock" '{"cmd":"status"}' | jget last.aborted)" = true ]
r=$(code -X POST "$U/api/v1/abort"); check "  abort when idle: 200 aborted false" re "$r $(cat "$T/body")" '^200 .*"aborted":false'
r=$(code -X POST -d '{"sample":7}' "$U/api/v1/measure"); check "measure with a number as sample: 400 ($r)" re "$r" '^400'
head -c 20000 /dev/zero | tr '\0' ' ' >"$T/big"
r=$(code -X POST --data-binary @"$T/big" "$U/api/v1/measure"); check "measure with a 20 kB body: 413 ($r)" re "$r" '^413'
r=$(code "$U/api/v1/measure"); check "GET measure: 405 ($r)" re "$r" '^405'
sleep 1
kill "$sse_pid" 2>/dev/null; wait "$sse_pid" 2>/dev/null
ev=$(sort "$T/events" | uniq -c | tr -s ' ' | tr '\n' ';')
check "events: state, progress and result ($ev)" re "$ev" 'progress;.*result;.*state;'
check "  two results (done, aborted)" [ "$(grep -c '^result$' "$T/events")" -eq 2 ]

# measurements
r=$(code "$U/api/v1/measurements"); list=$(cat "$T/body")
mid=$(jget measurements.1.id <<<"$list"); mdir=$(basename "$(jget measurements.1.path <<<"$list")")
check "GET measurements: 200, from the archive, newest first ($r: $(jget measurements.0.id <<<"$list") $(jget measurements.0.state <<<"$list"), $mid $(jget measurements.1.state <<<"$list"))" rc_and 0 0 re "$r $(jget measurements.0.id <<<"$list") $(jget measurements.0.state <<<"$list") $mid" "^200 application/json $id2 aborted $id\$"
check "  with sample, state, sigma median" re "$list" '"sample":"S1","state":"done".*"sigma_alpha_deg_median":7\.9|"sample":"S1","state":"done".*"sigma_alpha_deg_median":8\.0'
r=$(code "$U/api/v1/measurements?sample=S1&limit=1"); check "  ?sample=S1&limit=1: one row" [ "$($PY -c 'import json,sys; print(len(json.load(sys.stdin)["measurements"]))' <"$T/body")" = 1 ]
r=$(code "$U/api/v1/measurements?sample=nobody"); check "  ?sample=nobody: none" re "$(cat "$T/body")" '"measurements":\[\]'
r=$(code "$U/api/v1/measurements?limit=0"); check "  ?limit=0: 400 ($r)" re "$r" '^400'
r=$(code "$U/api/v1/measurements?limit=abc"); check "  ?limit=abc: 400 ($r)" re "$r" '^400'
r=$(code "$U/api/v1/measurements/$mid"); check "GET measurements/ID: its report.json ($r)" rc_and 0 0 re "$r $(jget format <"$T/body")" '^200 application/json facet-report/1$'
r=$(code "$U/api/v1/measurements/$mid/preview.png"); check "GET measurements/ID/preview.png ($r)" [ "$r" = "200 image/png" ]
cmp -s "$T/body" "$T/b/results/$mdir/preview.png"; check "  the file itself" [ $? -eq 0 ]
r=$(code "$U/api/v1/measurements/$mid/sigma_alpha.tiff"); check "GET measurements/ID/sigma_alpha.tiff ($r)" [ "$r" = "200 image/tiff" ]
r=$(code "$U/api/v1/measurements/$mdir/k_d.tiff"); check "  also by its directory name ($r)" [ "$r" = "200 image/tiff" ]
r=$(code "$U/api/v1/measurements/$id2"); check "the aborted one: 404, no files ($r: $(jget error <"$T/body"))" re "$r $(jget error <"$T/body")" "^404 application/json measurement $id2 aborted: it has no result files\$"
r=$(code "$U/api/v1/measurements/20991231T000000Z-none"); check "unknown id: 404 ($r)" re "$r" '^404'
r=$(code "$U/api/v1/measurements/999999"); check "unknown number: 404 ($r: $(jget error <"$T/body"))" re "$r $(jget error <"$T/body")" '^404 application/json no measurement 999999$'
r=$(code "$U/api/v1/measurements/$mid/nofile.txt"); check "unknown file: 404 ($r)" re "$r" '^404'
r=$(code "$U/api/v1/measurements/$mid/frames"); check "a directory of it: 404 ($r)" re "$r" '^404'
r=$(code --path-as-is "$U/api/v1/measurements/$mid/../../../../etc/passwd"); check "ID/../../etc/passwd: 4xx ($r)" re "$r" '^4[0-9][0-9] application/json'
r=$(code "$U/api/v1/measurements/$mid/..%2f..%2fetc%2fpasswd"); check "ID/..%2f..%2fetc%2fpasswd: 400 ($r)" re "$r" '^400'
r=$(code "$U/api/v1/measurements/$mid/%2e%2e"); check "ID/%2e%2e: 400 ($r)" re "$r" '^400'
r=$(code "$U/api/v1/measurements/..%2f..%2fetc"); check "ID ..%2f..%2fetc: 4xx ($r)" re "$r" "^4[0-9][0-9] application/json"
ln -s /etc/passwd "$T/b/results/$mdir/link.txt"
r=$(code "$U/api/v1/measurements/$mid/link.txt"); check "a symlink inside a result: 404 ($r)" re "$r" '^404'

# reload, metrics
r=$(code -X POST "$U/api/v1/reload"); check "POST reload: 200 applied now ($r)" rc_and 0 0 re "$r $(cat "$T/body")" '^200 .*"applied":"now"'
r=$(code "$U/metrics"); m=$(cat "$T/body")
check "GET /metrics: Prometheus text ($r)" [ "$r" = "200 text/plain; version=0.0.4; charset=utf-8" ]
check "  every sample named facet_*" bash -c '! grep -vE "^(#|facet_[a-z_]+(\{[^}]*\})? [0-9.e+-]+$)" <<<"$1" | grep -q .' _ "$m"
check "  measurements by outcome" re "$m" $'facet_measurements_total\\{outcome="ok"\\} 1\nfacet_measurements_total\\{outcome="failed"\\} 0\nfacet_measurements_total\\{outcome="aborted"\\} 1'
check "  frames kept" re "$m" 'facet_frames_kept_total [1-9]'
check "  stale frames rejected, drops, durations, LED on-time, clients" re "$m" 'facet_frames_stale_rejected_total [0-9].*facet_frames_dropped_total|facet_frames_dropped_total [0-9]+.*facet_frames_stale_rejected_total'
check "  the live view disturbed no recording: 0 dropped, 0 stale" re "$m" $'facet_frames_dropped_total 0\n.*facet_frames_stale_rejected_total 0\n'
check "  durations" re "$m" 'facet_measurement_duration_seconds_count 1'
check "  LED on-time" re "$m" 'facet_led_on_seconds_total\{use="alignment"\} [0-9.]*[1-9]'
check "  clients" re "$m" 'facet_clients\{frontend="http"\} [0-9]'

# shutdown with streams open
$HH sse "$port" 30 >/dev/null &
timeout 30 curl -s -o /dev/null "$U/api/v1/live.mjpg" &
sleep 1
t0=$(date +%s%N)
stop "$dpid"; rc=$?
ms=$((($(date +%s%N) - t0) / 1000000))
check "SIGTERM with an event stream and a live stream open: exit 0 in $ms ms (rc $rc)" rc_and $rc 0 [ "$ms" -lt 3000 ]

# --- the token -------------------------------------------------------------------
port=$(free_port)
tok=http-test-token-0123456789
printf '%s\n' "$tok" >"$T/b/token"
http_conf b g.conf "$port" "token_file = $T/b/token\n"
start b g.conf || exit 1
U=http://127.0.0.1:$port
r=$(code "$U/api/v1/status"); check "token: status without it: 401 ($r)" re "$r" '^401 application/json'
h=$(hdr "$U/api/v1/status"); check "  WWW-Authenticate: Bearer" re "$h" 'WWW-Authenticate: Bearer'
r=$(code -H "Authorization: Bearer wrong-token-0123456789" "$U/api/v1/status"); check "  a wrong one: 401 ($r)" re "$r" '^401'
r=$(code -H "Authorization: Bearer ${tok}x" "$U/api/v1/status"); check "  one character more: 401 ($r)" re "$r" '^401'
r=$(code -H "Authorization: Basic $tok" "$U/api/v1/status"); check "  not a bearer: 401 ($r)" re "$r" '^401'
r=$(code -H "Authorization: Bearer $tok" "$U/api/v1/status"); check "  the right one: 200 ($r)" re "$r" '^200'
r=$(code -X POST -d '{"sample":"x"}' "$U/api/v1/measure"); check "  measure without it: 401, nothing started ($r)" rc_and 0 0 re "$r $($H req "$T/b/facetd.sock" '{"cmd":"status"}' | jget state)" '^401 .* idle$'
r=$(code "$U/metrics"); check "  /metrics without it: 401 ($r)" re "$r" '^401'
r=$(code "$U/api/v1/live.mjpg"); check "  live.mjpg without it: 401 ($r)" re "$r" '^401'
r=$(code "$U/"); check "  the page itself needs none (it asks): 200 ($r)" re "$r" '^200'
stop "$dpid"

# --- TLS -----------------------------------------------------------------------------
if command -v openssl >/dev/null; then
	openssl req -x509 -newkey rsa:2048 -nodes -keyout "$T/b/key.pem" -out "$T/b/cert.pem" -days 2 \
		-subj /CN=127.0.0.1 >/dev/null 2>&1
	port=$(free_port)
	http_conf b s.conf "$port" "tls_cert = $T/b/cert.pem\ntls_key = $T/b/key.pem\n"
	start b s.conf || exit 1
	r=$(curl -s --cacert "$T/b/cert.pem" -o "$T/body" -w '%{http_code}' "https://127.0.0.1:$port/api/v1/status")
	check "TLS: status over https with the certificate: 200 ($r)" [ "$r" = 200 ]
	r=$(curl -s -o /dev/null -w '%{http_code}' "http://127.0.0.1:$port/api/v1/status")
	check "  plain http to it gets no answer ($r)" [ "$r" != 200 ]
	stop "$dpid"
else
	echo "SKIP: no openssl for the TLS check"
fi
printf 'short\n' >"$T/b/token"
"$FACETD" -c "$T/b/g.conf" 2>"$T/b/short.log"; rc=$?
check "a token shorter than 16 characters: refuses to start (rc $rc)" rc_and $rc 1 grep -q 'at least 16 characters' "$T/b/short.log"
finish

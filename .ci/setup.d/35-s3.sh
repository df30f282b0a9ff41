# An S3-compatible server for the tests that keep blobs on S3: moto's standalone server
# (`moto_server`, a real HTTP process speaking the S3 REST API; objects live in its memory), in a
# virtual environment of its own outside the clone, reinstalled only when the pin changes.
# Exports AORTA_SSM_S3_SERVER (the binary; tests start their own servers on free ports) and
# AORTA_SSM_S3_ENDPOINT (one server started here, fresh for every run, with the bucket
# `aorta-ssm-test`, for the API suite's run on S3 in .ci/run).
s3_pin="moto[server]==5.2.5"
s3_venv="$AORTA_SSM_TOOLS_DIR/s3-venv"
if [ ! -x "$s3_venv/bin/moto_server" ] || [ "$(cat "$s3_venv/.pin" 2>/dev/null)" != "$s3_pin" ]; then
    rm -rf "$s3_venv"
    python3 -m venv "$s3_venv"
    "$s3_venv/bin/pip" install -q --upgrade pip
    "$s3_venv/bin/pip" install -q "$s3_pin"
    echo "$s3_pin" > "$s3_venv/.pin"
fi
export AORTA_SSM_S3_SERVER="$s3_venv/bin/moto_server"

# The suite's server: the one a previous run left is stopped (by its recorded id), so each run
# starts from an empty store.
s3_port="${AORTA_SSM_S3_PORT:-9100}"
s3_pidfile="$AORTA_SSM_TOOLS_DIR/s3-server.pid"
if [ -s "$s3_pidfile" ]; then
    s3_old=$(cat "$s3_pidfile")
    if grep -q moto_server "/proc/$s3_old/cmdline" 2>/dev/null; then
        kill "$s3_old" 2>/dev/null || true
        for _ in $(seq 1 50); do kill -0 "$s3_old" 2>/dev/null || break; sleep 0.1; done
    fi
    rm -f "$s3_pidfile"
fi
nohup "$AORTA_SSM_S3_SERVER" -H 127.0.0.1 -p "$s3_port" \
    > "$AORTA_SSM_TOOLS_DIR/s3-server.log" 2>&1 < /dev/null &
echo $! > "$s3_pidfile"
export AORTA_SSM_S3_ENDPOINT="http://127.0.0.1:$s3_port"
s3_up=0
for _ in $(seq 1 100); do
    if "$s3_venv/bin/python" -c 'import sys, urllib.request; urllib.request.urlopen(sys.argv[1], timeout=2)' \
        "$AORTA_SSM_S3_ENDPOINT/" 2>/dev/null; then s3_up=1; break; fi
    sleep 0.2
done
if [ "$s3_up" != 1 ]; then
    echo "the S3 server did not start on port $s3_port:"
    cat "$AORTA_SSM_TOOLS_DIR/s3-server.log"
    exit 1
fi
# moto takes an unsigned bucket creation; the service itself never creates buckets.
"$s3_venv/bin/python" -c 'import sys, urllib.request
urllib.request.urlopen(urllib.request.Request(sys.argv[1], method="PUT"), timeout=10)' \
    "$AORTA_SSM_S3_ENDPOINT/aorta-ssm-test"
echo "S3 server (moto $s3_pin) at $AORTA_SSM_S3_ENDPOINT"

# A Python virtual environment outside the clone with the pinned tools of .ci/requirements.txt
# (schemathesis, h5py, ...); rebuilt when that file changes. Tests find it via AORTA_SSM_PYTHON.
venv="$AORTA_SSM_TOOLS_DIR/venv"
stamp="$venv/.requirements.sha256"
want=$(sha256sum .ci/requirements.txt | cut -d' ' -f1)
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    rm -rf "$venv"
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q --upgrade pip
    "$venv/bin/pip" install -q -r .ci/requirements.txt
    echo "$want" > "$stamp"
fi
export AORTA_SSM_PYTHON="$venv/bin/python"

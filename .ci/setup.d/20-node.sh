# playwright-core for the dashboard's browser test (tests/browser), pinned by its lockfile and
# installed with `npm ci` outside the clone; re-installed when the lockfile changes. It drives
# Debian's chromium (.ci/apt-packages.txt): no browser is downloaded. The test finds the
# modules through AORTA_SSM_NODE_MODULES.
command -v npm >/dev/null || { echo "npm is required for the browser test (it comes with nodejs)"; exit 1; }
browser_dir="$AORTA_SSM_TOOLS_DIR/browser"
stamp="$browser_dir/.package-lock.sha256"
want=$(sha256sum tests/browser/package-lock.json | cut -d' ' -f1)
if [ ! -f "$browser_dir/node_modules/playwright-core/package.json" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    rm -rf "$browser_dir"
    mkdir -p "$browser_dir"
    cp tests/browser/package.json tests/browser/package-lock.json "$browser_dir/"
    (cd "$browser_dir" && npm ci --no-audit --no-fund --ignore-scripts)
    echo "$want" > "$stamp"
fi
export AORTA_SSM_NODE_MODULES="$browser_dir/node_modules"

#!/usr/bin/env bash
# Opens every report.html in headless Chromium; fails on console errors or failed loads.
# Keeps a screenshot of the spiral's report in target/ as a CI artifact. Then drives the
# pages' relightable WebGL view over the DevTools protocol (.ci/check_view.js, with
# puppeteer-core from npm pointed at this Chromium; SwiftShader renders WebGL headless).
set -euo pipefail
out=$1
fail=0
mkdir -p target
for html in "$out"/*/*/report.html; do
  before=$fail
  log=$(mktemp)
  shot=target/report-$(basename "$(dirname "$(dirname "$html")")")-$(basename "$(dirname "$html")").png
  timeout 60 chromium --headless --no-sandbox --use-gl=angle --use-angle=swiftshader --enable-unsafe-swiftshader --disable-quic --no-first-run \
    --disable-background-networking --disable-component-update --disable-sync \
    --user-data-dir="$(mktemp -d)" --enable-logging=stderr --v=0 \
    --window-size=1280,2400 --screenshot="$shot" "file://$(realpath "$html")" 2>"$log" >/dev/null || true
  # "GL Driver Message … GPU stall due to ReadPixels" is SwiftShader's note on the
  # screenshot's readback of the WebGL canvas, not the page's.
  if grep -E "CONSOLE|Failed to load|ERR_FILE_NOT_FOUND|net::ERR" "$log" | grep -v -E "dbus|gcm|Fontconfig|GL Driver Message" ; then
    echo "FAILED: $html has console errors or failed requests"; fail=1
  fi
  [ -s "$shot" ] || { echo "FAILED: no screenshot of $html"; fail=1; }
  # Every image the page names must exist beside it.
  for img in $(grep -o -E '(src|href)="[^"#]*\.(png|svg)"' "$html" | sed -E 's/^(src|href)="//;s/"$//'); do
    [ -f "$(dirname "$html")/$img" ] || { echo "FAILED: $html names missing $img"; fail=1; }
  done
  [ "$fail" = "$before" ] && echo "ok $html → $shot"
  rm -f "$log"
done
npm_dir=target/ci-npm
mkdir -p "$npm_dir"
( cd "$npm_dir" && [ -d node_modules/puppeteer-core ] || npm install --silent --no-audit --no-fund puppeteer-core@24.43.1 >/dev/null )
CHROMIUM="$(command -v chromium)" VIEW_SHOT=spiral NODE_PATH="$npm_dir/node_modules" node .ci/check_view.js "$out" || fail=1
exit $fail

#!/usr/bin/env bash
# Re-vendors three.js for the web viewer (src/service/ui/vendor/three/) from the npm registry at
# the pinned version: only the files the page loads (the ES module build, the core module it
# imports, OrbitControls) and the licence. The page needs no bundler and no CDN.
set -euo pipefail
THREE_VERSION="${THREE_VERSION:-0.182.0}"
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
DEST="$ROOT/src/service/ui/vendor/three"
TMP="$(mktemp -d)"; trap 'rm -rf "$TMP"' EXIT
(cd "$TMP" && npm pack -q "three@$THREE_VERSION" >/dev/null && tar xzf "three-$THREE_VERSION.tgz")
mkdir -p "$DEST"
for f in build/three.module.min.js build/three.core.min.js examples/jsm/controls/OrbitControls.js LICENSE; do
  cp "$TMP/package/$f" "$DEST/"
done
echo "$THREE_VERSION" > "$DEST/VERSION"
echo "vendored three@$THREE_VERSION into $DEST"

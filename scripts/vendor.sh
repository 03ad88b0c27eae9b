#!/usr/bin/env bash
# make vendor: the page's JavaScript libraries from the npm registry into the package, so that
# `mlfst live` serves every script and style itself (no CDN at run time). The files are
# committed; run this only to change a version. Needs npm and the registry, nothing else.
set -euo pipefail
cd "$(dirname "$0")/.."
LEAFLET=1.9.4   # the plan view: pan, zoom, scale bar, canvas paths in metres (CRS.Simple)
UPLOT=1.6.32    # the followed drone's time series (state timeline, error against radius)
dest=src/mlfst/live/static/vendor
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && npm pack --silent "leaflet@$LEAFLET" "uplot@$UPLOT" >/dev/null)
tar -xzf "$tmp/leaflet-$LEAFLET.tgz" -C "$tmp" && mv "$tmp/package" "$tmp/leaflet"
tar -xzf "$tmp/uplot-$UPLOT.tgz" -C "$tmp" && mv "$tmp/package" "$tmp/uplot"
rm -rf "$dest" && mkdir -p "$dest"
cp "$tmp/leaflet/dist/leaflet.js" "$tmp/leaflet/dist/leaflet.css" "$tmp/leaflet/LICENSE" "$dest/"
mv "$dest/LICENSE" "$dest/LICENSE-leaflet"
cp "$tmp/uplot/dist/uPlot.iife.min.js" "$tmp/uplot/dist/uPlot.min.css" "$dest/"
cp "$tmp/uplot/LICENSE" "$dest/LICENSE-uplot"
printf 'leaflet %s\nuplot %s\n' "$LEAFLET" "$UPLOT" > "$dest/VERSIONS"
echo "vendored leaflet $LEAFLET and uPlot $UPLOT into $dest"

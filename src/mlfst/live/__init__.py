"""`mlfst live`: the monitor's fleet on a web page, in the monitor's process.

The package's modules, each importing only those above it:
- `fleet`: `LiveFleet`, what the page shows, kept from the monitor's JSON lines;
- `feed`: `LiveFeed`, every source through one `Monitor` (the monitor's own `StreamRun`) into
  the fleet;
- `app`: the Starlette application (the page, server-sent events), uvicorn, and the CLI entry
  (`live_main`);
- `browser`: the system's Chromium under Playwright (tests, screenshots, the load benchmark);
- `screenshots`, `bench`: `make screenshots`, `make bench-live`.

static/ holds the page (index.html, live.js, live.css) and the vendored Leaflet and uPlot
(scripts/vendor.sh, `make vendor`).
"""

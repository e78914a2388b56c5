#!/usr/bin/env bash
# Find Debian's headless Chromium (and its chromedriver, for the JupyterLab test) for the browser tests,
# installing both where we are root.
# Prints the path; exits 1 (and the browser test skips, saying why) where it cannot be had.
set -u
if command -v chromedriver >/dev/null 2>&1; then
  for c in chromium chromium-browser google-chrome; do
    if command -v "$c" >/dev/null 2>&1; then command -v "$c"; exit 0; fi
  done
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver) >/dev/null 2>&1
  if command -v chromium >/dev/null 2>&1; then command -v chromium; exit 0; fi
fi
echo "chromium not found and could not be installed (needs root and apt-get)" >&2
exit 1

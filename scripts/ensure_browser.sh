#!/usr/bin/env bash
# Make sure Debian's chromium and chromedriver are present for the browser tests
# (tests/test_annotator_browser.py, marked `browser`). Playwright cannot download
# browsers here, so the system packages are used. Installs them with apt-get when
# missing and running as root; otherwise says what to run. Exits 0 in both cases:
# without a browser the browser tests skip and name the reason.
set -u

have() { command -v "$1" >/dev/null 2>&1; }

browser=""
for b in chromium chromium-browser; do
    if have "$b"; then browser="$b"; break; fi
done

if [ -n "$browser" ] && have chromedriver; then
    echo "ensure_browser: found $(command -v "$browser") and $(command -v chromedriver)"
    exit 0
fi

if [ "$(id -u)" -eq 0 ] && have apt-get; then
    echo "ensure_browser: installing chromium and chromium-driver with apt-get"
    export DEBIAN_FRONTEND=noninteractive
    if apt-get update -qq && apt-get install -y -qq chromium chromium-driver >/dev/null; then
        echo "ensure_browser: installed $(command -v chromium) and $(command -v chromedriver)"
        exit 0
    fi
    echo "ensure_browser: apt-get failed; the browser tests will be skipped" >&2
    exit 0
fi

echo "ensure_browser: chromium/chromedriver missing and not root; run" \
     "'sudo apt-get install -y chromium chromium-driver' to enable the browser tests" >&2
exit 0

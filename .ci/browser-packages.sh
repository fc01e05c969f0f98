#!/usr/bin/env bash
# Install the Debian packages of the real browser the web faceplate's tests drive
# (tests/web/, marker browser): chromium and its WebDriver, chromium-driver (selenium talks to
# /usr/bin/chromedriver; nothing is downloaded at test time).
# Idempotent, quiet, needs root when something is missing (.ci/debian-packages.sh).
set -euo pipefail
exec bash "$(dirname "$0")/debian-packages.sh" browser-packages chromium chromium-driver

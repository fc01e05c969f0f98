#!/usr/bin/env bash
# usage: debian-packages.sh LABEL PACKAGE...
# Install the Debian packages that are not installed yet (LABEL prefixes the messages).
# Idempotent: does nothing (and needs no network) when all are already installed.
# Must run as root on Debian/Ubuntu. Quiet unless something fails.
set -euo pipefail
label="$1"
shift
missing=()
for p in "$@"; do
  if [[ "$(dpkg-query -W -f='${db:Status-Status}' "$p" 2>/dev/null)" != installed ]]; then
    missing+=("$p")
  fi
done
if (( ${#missing[@]} == 0 )); then
  exit 0
fi
if (( EUID != 0 )); then
  echo "$label: installing ${missing[*]} needs root" >&2
  exit 1
fi
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
export DEBIAN_FRONTEND=noninteractive
if ! { apt-get update -qq && apt-get install -y -qq --no-install-recommends "${missing[@]}"; } >"$log" 2>&1; then
  cat "$log" >&2
  echo "$label: apt-get failed installing ${missing[*]}" >&2
  exit 1
fi

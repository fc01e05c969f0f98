#!/usr/bin/env bash
# Install what the OPC UA interoperability tests (pytest -m opcua_interop, tests/interop/) need:
#   nodejs, npm        Debian packages, when `node` or `npm` is missing (needs root then)
#   node-opcua-client  the version pinned by tests/interop/node_opcua/package-lock.json, with
#                      `npm ci` into a cache outside the checkout:
#                      ${SMCRT_NODE_OPCUA:-${XDG_CACHE_HOME:-$HOME/.cache}/smc-runtime/node-opcua}
# Idempotent: does nothing (and needs no network) when node and npm exist and the cache holds
# an install of that very lock file (its sha256 in .installed-lock.sha256). Concurrent runs
# wait for each other (flock); an install is made beside the cache and moved in when complete.
# Quiet unless something fails.
set -euo pipefail
src="$(cd "$(dirname "$0")/../tests/interop/node_opcua" && pwd)"
dest="${SMCRT_NODE_OPCUA:-${XDG_CACHE_HOME:-$HOME/.cache}/smc-runtime/node-opcua}"
log="$(mktemp)"
trap 'rm -f "$log"' EXIT

fail() {
  cat "$log" >&2
  echo "opcua-interop: $*" >&2
  exit 1
}

if ! command -v node >/dev/null || ! command -v npm >/dev/null; then
  if (( EUID != 0 )); then
    echo "opcua-interop: installing the Debian packages nodejs and npm needs root" >&2
    exit 1
  fi
  export DEBIAN_FRONTEND=noninteractive
  { apt-get update -qq && apt-get install -y -qq --no-install-recommends nodejs npm; } >"$log" 2>&1 \
    || fail "apt-get failed installing nodejs npm"
fi

want="$(sha256sum "$src/package-lock.json" | cut -d' ' -f1)"
mkdir -p "$(dirname "$dest")"
exec 9>"$dest.lock"
flock 9
if [[ "$(cat "$dest/.installed-lock.sha256" 2>/dev/null)" == "$want" ]]; then
  exit 0
fi
tmp="$dest.new.$$"
rm -rf "$tmp"
mkdir -p "$tmp"
cp "$src/package.json" "$src/package-lock.json" "$tmp/"
# --ignore-scripts: no package of this lock needs an install script
npm ci --prefix "$tmp" --no-audit --no-fund --ignore-scripts --loglevel=error >"$log" 2>&1 \
  || { rm -rf "$tmp"; fail "npm ci of $src/package-lock.json failed"; }
# The lock's packages declare node >= 20 (@peculiar/x509, @ster5/global-mutex): check that
# this node loads them rather than let every test fail on it.
NODE_PATH="$tmp/node_modules" node -e 'require("node-opcua-client")' >"$log" 2>&1 \
  || { rm -rf "$tmp"; fail "node-opcua-client does not load with node $(node --version)"; }
echo "$want" >"$tmp/.installed-lock.sha256"
rm -rf "$dest"
mv "$tmp" "$dest"

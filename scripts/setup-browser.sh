#!/usr/bin/env bash
# Installs Debian's chromium for the browser tests (tests/web drive it with Playwright), only when missing.
set -euo pipefail
if [ -x /usr/bin/chromium ]; then
  exit 0
fi
if [ "$(id -u)" != 0 ]; then
  echo "setup: /usr/bin/chromium is missing (the browser tests need it); install the chromium package with apt-get (needs root)" >&2
  exit 1
fi
echo "setup: installing chromium with apt-get"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends chromium fonts-dejavu-core >/dev/null

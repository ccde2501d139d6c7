#!/usr/bin/env bash
# Installs the system packages the *tests* need, only when they are missing (`make setup` / `make test`).
# PostgreSQL: the database tests run against a real server started in a temporary folder. Running the
# station needs none of this (`make run` never calls this script).
set -euo pipefail
need=()
ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || need+=(postgresql)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" != 0 ]; then
    echo "setup: missing system packages for the tests: ${need[*]}; install them with apt-get (needs root)" >&2
    exit 1
  fi
  echo "setup: installing ${need[*]} with apt-get"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
fi

#!/usr/bin/env bash
# Installs Debian packages (as root), one apt-get at a time: the tests that provision what
# they need (Chromium, Slurm) may run at once, and apt allows one writer. Usage:
#   tools/apt-install.sh PACKAGE...
set -euo pipefail
if [ "$(id -u)" -ne 0 ]; then
  echo "apt-install: installing $* needs root (this is uid $(id -u))" >&2
  exit 3
fi
command -v apt-get >/dev/null || { echo "apt-install: no apt-get on this machine" >&2; exit 3; }
exec 9>/tmp/multigrasp-apt.lock
flock 9
export DEBIAN_FRONTEND=noninteractive
if ! apt-get install -y -qq --no-install-recommends "$@" >/dev/null 2>&1; then
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "$@" >/dev/null
fi

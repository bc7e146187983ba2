#!/usr/bin/env bash
# Puts a headless Chromium on PATH for the HTML report test: Debian's chromium-headless-shell
# (and a font), installed with apt as root. Prints the browser's path; does nothing but that
# when one is already there. Exit 3: it cannot be installed here (not root, no apt).
set -euo pipefail
find_browser() {
  for name in chromium-headless-shell chromium chromium-browser; do
    if command -v "$name" >/dev/null 2>&1; then command -v "$name"; return 0; fi
  done
  return 1
}
if find_browser; then exit 0; fi
echo "setting up Debian's chromium-headless-shell (apt)" >&2
"$(dirname "$0")/apt-install.sh" chromium-headless-shell fonts-dejavu-core
find_browser

#!/usr/bin/env bash
# Print the path of a headless-capable Chromium, installing Debian's `chromium` with apt if missing.
# Used by `make test` (the report test loads the HTML report in it). Prints nothing and exits 1 when
# it cannot be installed (no apt, no root, no network): the test then skips with that reason.
set -u
for b in chromium chromium-browser google-chrome; do
  if p=$(command -v "$b" 2>/dev/null); then echo "$p"; exit 0; fi
done
if command -v apt-get >/dev/null 2>&1; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1 && SUDO="sudo -n"
  { $SUDO apt-get install -y -q chromium || { $SUDO apt-get update -q && $SUDO apt-get install -y -q chromium; }; } >&2
fi
p=$(command -v chromium 2>/dev/null) && { echo "$p"; exit 0; }
echo "chromium: not installed and apt-get could not install it" >&2
exit 1

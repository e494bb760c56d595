#!/usr/bin/env bash
# What `make test` needs beyond Python packages: Debian's chromium, for the screenshot test
# (tests/dashboards/test_screenshot.py drives `palletrone-review --screenshot` in headless Chromium).
#
# Found on PATH (chromium or chromium-browser) or at /usr/bin/chromium: nothing to do. Otherwise it is installed with
# apt-get when this machine allows it (root, or passwordless sudo); where it does not, a warning says so and the test
# will fail with a message naming the package. APT_GET and CHROMIUM_PATH (default /usr/bin/chromium) override the
# apt-get command and the fixed place looked at (for the script's own test, tests/test_fresh_machine.py).
set -euo pipefail

have_chromium() {
  command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || [ -x "${CHROMIUM_PATH:-/usr/bin/chromium}" ]
}

if have_chromium; then
  exit 0
fi

apt_get=${APT_GET:-apt-get}
if ! command -v "$apt_get" >/dev/null 2>&1; then
  echo "warning: chromium is not installed and there is no apt-get here to install it;" \
       "the screenshot test will fail (install Debian's chromium package)" >&2
  exit 0
fi
if [ "$(id -u)" -eq 0 ]; then
  sudo=()
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
  sudo=(sudo -n)
else
  echo "warning: chromium is not installed and installing it needs root (sudo apt-get install chromium);" \
       "the screenshot test will fail until it is installed" >&2
  exit 0
fi
echo "installing Debian's chromium (for the screenshot test)" >&2
"${sudo[@]}" "$apt_get" update -qq >/dev/null
DEBIAN_FRONTEND=noninteractive "${sudo[@]}" "$apt_get" install -y -qq chromium >/dev/null
if ! have_chromium; then
  echo "error: apt-get installed chromium but it is not on PATH nor at ${CHROMIUM_PATH:-/usr/bin/chromium}" >&2
  exit 1
fi

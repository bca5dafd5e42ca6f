#!/usr/bin/env bash
# System libraries the Python packages need: Open3D loads libusb-1.0 at import.
set -euo pipefail
if ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  exit 0
fi
echo "system-deps: Open3D needs libusb-1.0 (Debian package libusb-1.0-0); installing it" >&2
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq libusb-1.0-0; }
elif command -v sudo >/dev/null && command -v apt-get >/dev/null; then
  sudo apt-get install -y -qq libusb-1.0-0
else
  echo "system-deps: error: install libusb-1.0 with your package manager (Debian/Ubuntu: apt-get install libusb-1.0-0)" >&2
  exit 1
fi

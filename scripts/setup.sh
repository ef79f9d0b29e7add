#!/usr/bin/env bash
# Sets up lunarviz on a fresh Debian 12 machine (run as root or with sudo rights).
#   bash scripts/setup.sh          # runtime: system libraries, .venv, the package
#   bash scripts/setup.sh --test   # the same, plus the test tools and Debian's chromium
#   bash scripts/setup.sh --bench  # the same as --test, plus pcl-tools (python -m bench's PCL peer)
# Idempotent: a second run only checks what is there.
set -euo pipefail
cd "$(dirname "$0")/.."

want_test=0
want_bench=0
[ "${1:-}" = "--test" ] && want_test=1
[ "${1:-}" = "--bench" ] && want_test=1 && want_bench=1

# System packages. libusb-1.0-0: Open3D's wheel links it ("libusb-1.0.so.0: cannot open shared
# object file" otherwise); libgomp1: Open3D/OpenCV's OpenMP runtime; chromium: the viewer tests;
# cloudcompare xvfb xauth: tests/test_cloud_readers.py opens clouds in CloudCompare under xvfb-run.
pkgs=(libusb-1.0-0 libgomp1 libgl1 libglib2.0-0)
[ "$want_test" = 1 ] && pkgs+=(chromium cloudcompare xvfb xauth)
# pcl-tools: pcl_sac_segmentation_plane, the PCL plane fit `python -m bench` compares against.
[ "$want_bench" = 1 ] && pkgs+=(pcl-tools)
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  echo "setup: installing Debian packages: ${missing[*]}" >&2
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($PY --version)" >&2
  "$PY" -m venv .venv
fi
extra=""
[ "$want_test" = 1 ] && extra="[test]"
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".${extra}"
.venv/bin/python -c "import lunarviz, open3d, cv2" \
  || { echo "setup: lunarviz does not import; see the messages above" >&2; exit 1; }
echo "setup: ready (.venv/bin/lunarviz)" >&2

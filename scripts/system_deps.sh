#!/usr/bin/env bash
# The Debian packages some tests use, installed when missing (as root, with apt-get):
#   libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri  headless OpenGL (EGL on Mesa's llvmpipe) for the
#                                                check of MaterialX's generated GLSL
#   chromium                                     a headless browser for the /docs page test
# Without root or apt-get nothing is installed and those tests are skipped, each saying why.
set -u
PACKAGES=(libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri chromium)
missing=()
for p in "${PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
    echo "note: not installing ${missing[*]} (needs root and apt-get): the tests that use them will be skipped" >&2
    exit 0
fi
echo "installing ${missing[*]} (Debian packages for the GLSL and /docs tests)" >&2
export DEBIAN_FRONTEND=noninteractive
if ! { apt-get update -qq && apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null; }; then
    echo "note: apt-get could not install ${missing[*]}: the tests that use them will be skipped" >&2
fi
exit 0
